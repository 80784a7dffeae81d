"""The robot contract is enough for a third party: the example robot package (examples/ufo-robot-template, the
primitive-built `template-biped`) is built into a wheel, installed into a folder of its own, listed by
`ufo plugins` there (and only there), validated by `ufo robot show`, stands under PD with zero action, and
trains with a real `ufo train` process.

As in tests/test_agent_template.py, the wheel goes into a `--target` folder put on PYTHONPATH (the test runs
inside a venv itself), the template is copied before building (pip builds a local folder in place), and the
in-process tests read the plugin through a registry of their own, after the process-wide one was discovered
without it, so that no other test sees the robot."""

from __future__ import annotations

import shutil
import sys
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
import yaml

from tests.plugin_install import install_wheel, installed_here, run_ufo
from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.registry import Registry, get_registry
from ufo_core.robot.draft import draft_spec
from ufo_core.robot.model import RobotModel
from ufo_core.train.run_log import read_metrics

TEMPLATE = Path(__file__).resolve().parents[1] / "examples" / "ufo-robot-template"
PROJECT = tomllib.loads((TEMPLATE / "pyproject.toml").read_text())["project"]
DIST, VERSION, ROBOT, PACKAGE = PROJECT["name"], PROJECT["version"], "template-biped", "ufo_robot_template"
MM = 1e-3
#: Standing with zero action: the root stays within this of the standing height for the whole 2 s ...
STAND_TOLERANCE = 5 * MM
#: ... and the pelvis within this of upright (radians).
TILT_TOLERANCE = 0.02

# A few hundred env steps with 4 worlds, one thread and 32-wide networks: rows at 128 and 256 steps, FB
# updates from step 128 (two of them).
SMALL = ["--robot", ROBOT, "--preset", "tiny", "--num-envs", "4", "--seed", "3",
         "--set", "env.threads=1", "--set", "train.tensorboard=false", "--set", "train.seed_steps=128",
         "--set", "train.update_every=64", "--set", "train.num_updates=1", "--set", "train.buffer_size=2048",
         "--set", "train.log_every=128", "--set", "train.checkpoint_every=256", "--set", "agent.batch_size=64",
         "--set", "agent.forward.hidden=32", "--set", "agent.critic.hidden=32", "--set", "agent.aux_critic.hidden=32",
         "--set", "agent.actor.hidden=32", "--set", "agent.rollout_expert_length=20",
         "--set", "agent.update_z_every_step=10"]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The template built into a wheel and installed (not editable) into a folder of its own."""
    return install_wheel(TEMPLATE, tmp_path_factory.mktemp("robot-template"))


@pytest.fixture(scope="module")
def robot(site):
    """The installed plugin's robot, found through a registry discovered with the wheel's folder importable,
    compiled and validated; the folder leaves sys.path (and the package sys.modules) afterwards."""
    get_registry()  # the process-wide registry is discovered without the plugin, so no other test sees it
    here = installed_here(DIST)  # before the wheel's folder is on sys.path, where importlib.metadata finds it too
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(site))
        try:
            registry = Registry.discover()
            assert (ROBOT in get_registry().items["robots"]) == here
            record = next(p for p in registry.plugins if p.distribution == DIST)
            assert record.ok and record.registered == {"robots": [ROBOT]}, record.errors
            yield RobotModel.load(registry.robot(ROBOT))
        finally:
            for name in [m for m in sys.modules if m == PACKAGE or m.startswith(f"{PACKAGE}.")]:
                del sys.modules[name]


# ---------------------------------------------------------------------------------------------- as a user
def test_plugins_lists_the_robot_where_it_is_installed_only(site, tmp_path):
    bare = run_ufo("plugins", cwd=tmp_path)
    assert bare.returncode == 0, bare.stderr
    here = installed_here(DIST)  # listed without the wheel's folder only if installed in this environment too
    assert (DIST in bare.stdout) == here and (ROBOT in bare.stdout) == here
    result = run_ufo("plugins", cwd=tmp_path, site=site)
    assert result.returncode == 0, result.stderr
    (line,) = [ln for ln in result.stdout.splitlines() if DIST in ln]  # once, even when also installed here
    assert f"{DIST} {VERSION}" in line and f"{PACKAGE}.plugin" in line and "BROKEN" not in line
    assert f"robots: {ROBOT}" in result.stdout


def test_robot_show_validates_against_the_installed_mjcf_and_sim_info_builds_the_env(site, tmp_path):
    shown = run_ufo("robot", "show", ROBOT, cwd=tmp_path, site=site)
    assert shown.returncode == 0, shown.stderr + shown.stdout
    mjcf = site / PACKAGE / "models" / "template_biped.xml"
    assert f"MJCF: {mjcf}" in shown.stdout and "(validated)" in shown.stdout
    assert "left_ankle_pitch_joint" in shown.stdout and "118.435" in shown.stdout  # Kp from armature 0.03
    info = run_ufo("sim", "info", "--robot", ROBOT, "--num-envs", "2", cwd=tmp_path, site=site)
    assert info.returncode == 0, info.stderr + info.stdout
    assert f"{ROBOT}: nq 28, nv 27, nu 21" in info.stdout and "left_ankle_roll_link" in info.stdout


def test_train_fb_tiny_on_the_robot(site, tmp_path):
    result = run_ufo("train", "--algo", "fb", "--env-steps", "256", "--out", "run", *SMALL, cwd=tmp_path, site=site)
    assert result.returncode == 0, result.stderr + result.stdout
    run = tmp_path / "run"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["robot"] == ROBOT and cfg["env"]["num_envs"] == 4 and cfg["agent"]["actor"]["hidden"] == 32
    assert (run / "report.md").read_text().startswith(f"# fb on {ROBOT}")
    rows = read_metrics(run / "metrics.csv")
    assert [r["env_steps"] for r in rows] == [0, 128, 256] and rows[-1]["updates"] == 2  # 0: step-0 evaluation
    assert np.isfinite(rows[-1]["train/fb_loss"]) and 0 < rows[-1]["rollout/root_height"] < 1.0


# ---------------------------------------------------------------------------------------------- in process
def test_spec_agrees_with_its_mjcf_and_ufo_robot_init_drafts_it(robot, tmp_path, monkeypatch):
    """Joints are the actuated joints in actuator (= qpos) order with the MJCF's armature and motor torque
    limits; the default pose and standing height are the `stand` keyframe, which puts the soles at z = 0; and
    the draft `ufo robot init` makes of the MJCF agrees with the reviewed spec on all of that."""
    m, spec = robot.model, robot.spec
    assert spec.num_joints == 21 and robot.control_order_matches_model
    assert spec.joint_names == [m.joint(int(m.actuator_trnid[a, 0])).name for a in range(m.nu)]
    np.testing.assert_array_equal([j.armature for j in spec.joints], m.dof_armature[robot.dof_addr])
    np.testing.assert_array_equal(spec.effort_limit, m.actuator_ctrlrange[:, 1])
    stand = m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "stand")]
    np.testing.assert_allclose(robot.default_qpos(), stand)
    data = mujoco.MjData(m)
    data.qpos[:] = robot.default_qpos()
    mujoco.mj_kinematics(m, data)
    for foot in ("left_foot", "right_foot"):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, foot)
        assert abs(data.geom_xpos[g, 2] - m.geom_size[g, 2]) < 0.1 * MM  # the box's bottom face at z = 0
        assert data.geom_xmat[g].reshape(3, 3)[2, 2] == pytest.approx(1.0)  # and level
    assert m.body_subtreemass[1] == pytest.approx(20.5)

    draft, _ = draft_spec(robot.mjcf_path, ROBOT)
    assert draft.joint_names == spec.joint_names and draft.standing_height == spec.standing_height
    for d, s in zip(draft.joints, spec.joints, strict=True):
        assert (d.default_pos, d.effort_limit, d.armature) == (s.default_pos, s.effort_limit, s.armature), s.name
    assert draft.ankle_roll_joints == spec.ankle_roll_joints and draft.key_bodies.left_foot == "left_ankle_roll_link"

    own = tmp_path / "my_biped.xml"  # a user's own copy of the model wins over the packaged one
    shutil.copy(robot.mjcf_path, own)
    monkeypatch.setenv("UFO_TEMPLATE_BIPED_MJCF", str(own))
    assert spec.mjcf.resolve(spec.name) == own.resolve()


def test_stands_under_pd_with_zero_action_for_2_s(robot):
    """From the default pose, zero action (PD targets = default pose) holds the root at the standing height
    and the pelvis upright for 2 s, without domain randomisation or observation noise."""
    cfg = EnvConfig(num_envs=2, backend="mujoco", threads=1, noise=ObservationNoise(enabled=False),
                    domain_rand=DomainRandomization.off())
    env = HumanoidEnv(robot, cfg)
    env.reset_to(torch.arange(2), None)
    heights, tilts = [], []
    for _ in range(round(2.0 * cfg.control_hz)):
        result = env.step(torch.zeros(2, robot.spec.num_joints))
        assert not result.truncated.any()
        qpos = env.backend.state().qpos
        heights.append(qpos[:, 2].clone())
        tilts.append(2 * torch.asin(qpos[:, 4:7].norm(dim=-1).clamp(max=1)))  # rotation angle of the root
    heights, tilts = torch.stack(heights), torch.stack(tilts)
    error = (heights - robot.spec.standing_height).abs().max().item()
    assert error < STAND_TOLERANCE, f"root height off by {error * 1e3:.1f} mm"
    assert tilts.max().item() < TILT_TOLERANCE
    feet = [env.sim.contact_slot(b) for b in robot.spec.contact_bodies]
    load = env.backend.state().contact_force[:, feet, 2].sum(dim=1)  # the feet carry the weight
    weight = float(robot.model.body_subtreemass[1]) * 9.81
    torch.testing.assert_close(load, torch.full_like(load, weight), rtol=0.05, atol=0.0)
