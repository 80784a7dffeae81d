"""The "capsules" collider style (EnvConfig.colliders, simplify_collisions(shapes="capsules")).

Truth: the "fitted" model of the same robot (its foot boxes' sole contacts, masses, inertias), MuJoCo's own
plane contacts, the box → capsule rules on boxes with known answers, and MuJoCo C against MuJoCo-Warp on
warp's CPU device with the tolerances of benchmarks/sim_throughput.py (as tests/test_sim_backends.py).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import ConfigError
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel
from ufo_core.robot.simplify import (
    FOOT_CAPSULE_RADIUS,
    FOOT_ROWS,
    box_half_sizes,
    capsules_for_box,
    geom_type_counts,
    simplify_collisions,
)
from ufo_core.sim.model_builder import SimModel, build_sim_model, foot_bodies

ROOT = Path(__file__).resolve().parents[1]
K1_MJCF = ROOT.parent / "shared" / "robots" / "booster_k1" / "K1_22dof.xml"
CLIP = ROOT.parent / "shared" / "data" / "motions" / "lafan1_g1" / "walk1_subject1.csv"
G = mujoco.mjtGeom
#: Support rectangle (m) and sole height (m) of the capsule soles against the fitted boxes.
SUPPORT_TOL, SOLE_HEIGHT_TOL = 5e-3, 2e-3


def _load(name: str, monkeypatch: pytest.MonkeyPatch) -> RobotModel:
    if name == "booster-k1":
        if not K1_MJCF.is_file():
            pytest.skip(f"needs the Booster K1 model at {K1_MJCF}")
        monkeypatch.setenv("UFO_K1_MJCF", str(K1_MJCF))
    try:
        return RobotModel.load(get_registry().robot(name))
    except ConfigError as exc:  # the asset packages are optional
        pytest.skip(f"{name} not available: {exc}")


@pytest.fixture(scope="module")
def capsule_sim(robot) -> SimModel:
    return build_sim_model(robot, colliders="capsules")


# ---------------------------------------------------------------------- G1
def test_g1_capsule_model_has_only_capsules_spheres_and_the_floor(sim, capsule_sim):
    assert geom_type_counts(sim.model) == {"plane": 1, "box": 11, "capsule": 13, "cylinder": 4, "sphere": 8}
    # 11 boxes -> 3 spheres + 8 capsules, 4 cylinders -> 2 spheres + 2 capsules; the feet's 8 spheres stay
    assert geom_type_counts(capsule_sim.model) == {"plane": 1, "capsule": 21, "sphere": 15}
    m = capsule_sim.model
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0]
    assert all(m.geom_contype[g] or m.geom_conaffinity[g] for g in robot_geoms)
    assert len(robot_geoms) == sim.model.ngeom - 1  # one for one: G1's feet are spheres, not boxes


def test_capsule_model_keeps_masses_inertias_and_kinematics(sim, capsule_sim):
    a, b = sim.model, capsule_sim.model
    assert (a.nq, a.nv, a.nbody, a.nu, a.njnt) == (b.nq, b.nv, b.nbody, b.nu, b.njnt)
    for name in ("body_mass", "body_inertia", "body_ipos", "body_pos", "body_quat", "jnt_range", "dof_armature",
                 "actuator_gainprm", "actuator_biasprm", "actuator_forcerange"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    np.testing.assert_allclose(np.abs(np.sum(a.body_iquat * b.body_iquat, axis=1)), 1.0, atol=1e-12)
    assert capsule_sim.sensor_bodies == sim.sensor_bodies


def test_g1_feet_keep_their_contact_geoms(robot, sim, capsule_sim):
    """G1's fitted feet are four 5 mm spheres each (the MJCF's own): the capsule style keeps them as they are."""
    for foot in foot_bodies(robot):
        a, b = (_foot_geoms(s.model, foot) for s in (sim, capsule_sim))
        assert len(a) == len(b) == 4
        for name in ("geom_type", "geom_size", "geom_pos", "geom_friction", "geom_condim", "geom_priority"):
            np.testing.assert_array_equal(getattr(capsule_sim.model, name)[b], getattr(sim.model, name)[a])


def test_g1_capsule_model_pd_stand(robot, capsule_sim):
    """Mirrors tests/test_env_resets_dr.py: zero action keeps the root above 0.6 m for the first 0.5 s (this
    G1 tips over after about 1 s under PD alone, 0.98 s in both collider styles), and without gravity the PD
    holds the default pose within 1e-3 rad for 2 s with contacts on, so no capsule pushes a neighbour."""
    cfg = EnvConfig(num_envs=1, backend="mujoco", threads=2, noise=ObservationNoise(enabled=False),
                    domain_rand=DomainRandomization.off(), colliders="capsules")
    env = HumanoidEnv(robot, cfg, sim=capsule_sim)
    env.reset()
    for _ in range(25):
        env.step(torch.zeros(1, robot.spec.num_joints))
        assert env.backend.state().qpos[0, 2] > 0.6
    model = copy.deepcopy(capsule_sim.model)
    model.opt.gravity[:] = 0.0
    env = HumanoidEnv(robot, cfg, sim=dataclasses.replace(capsule_sim, model=model))
    env.reset()
    worst = 0.0
    for _ in range(100):
        env.step(torch.zeros(1, robot.spec.num_joints))
        q = env.backend.state().qpos[0, env.qpos_addr]
        worst = max(worst, float((q - env.default_pos).abs().max()))
    assert worst < 1e-3


def test_env_config_threads_the_style_to_the_model(robot):
    cfg = EnvConfig(num_envs=1, backend="mujoco", threads=1, colliders="capsules")
    env = HumanoidEnv(robot, cfg)
    assert not np.isin(env.sim.model.geom_type, [G.mjGEOM_BOX, G.mjGEOM_CYLINDER, G.mjGEOM_MESH]).any()
    assert EnvConfig().colliders == "capsules"  # the default (tests/test_env_parity.py says why)
    fitted = HumanoidEnv(robot, cfg.model_copy(update={"colliders": "fitted"}))
    assert np.isin(fitted.sim.model.geom_type, [G.mjGEOM_BOX, G.mjGEOM_CYLINDER]).any()
    with pytest.raises(ValueError, match="colliders"):
        EnvConfig(colliders="boxes")


# ---------------------------------------------------------------------- other robots, foot soles
@pytest.mark.parametrize("name", ["booster-k1", "h1", "booster-t1"])
def test_other_robots_build_with_capsules(name, monkeypatch):
    robot = _load(name, monkeypatch)
    fitted, capsules = (build_sim_model(robot, colliders=c) for c in ("fitted", "capsules"))
    m = capsules.model
    robot_types = {int(m.geom_type[g]) for g in range(m.ngeom) if m.geom_bodyid[g] > 0}
    assert robot_types <= {int(G.mjGEOM_CAPSULE), int(G.mjGEOM_SPHERE)}, geom_type_counts(m)
    np.testing.assert_array_equal(m.body_mass, fitted.model.body_mass)
    np.testing.assert_array_equal(m.body_inertia, fitted.model.body_inertia)


@pytest.mark.parametrize("name", ["g1", "booster-t1", "booster-k1"])
def test_sole_support_rectangle_and_height_match_the_fitted_feet(name, monkeypatch):
    """Both models stand at qpos0 with their soles 1 mm into the floor; MuJoCo's floor contacts on each foot,
    in the foot's frame, span the same rectangle (x, y min/max) at the same height."""
    robot = _load(name, monkeypatch)
    fitted, capsules = (build_sim_model(robot, colliders=c).model for c in ("fitted", "capsules"))
    feet = foot_bodies(robot)
    for foot in feet:
        a, b = _sole_contacts(fitted, feet, foot), _sole_contacts(capsules, feet, foot)
        box_feet = any(fitted.geom_type[g] == G.mjGEOM_BOX for g in _foot_geoms(fitted, foot))
        if box_feet:  # one box: its 4 sole corners; FOOT_ROWS capsules: 2 segment ends each
            assert (len(a), len(b)) == (4, 2 * FOOT_ROWS), (foot, len(a), len(b))
        for lo_hi in (np.min, np.max):
            np.testing.assert_allclose(lo_hi(b[:, :2], axis=0), lo_hi(a[:, :2], axis=0), atol=SUPPORT_TOL,
                                       err_msg=f"{name} {foot} support rectangle")
        assert abs(b[:, 2].mean() - a[:, 2].mean()) < SOLE_HEIGHT_TOL, f"{name} {foot} sole height"
        np.testing.assert_allclose(b[:, 2], b[:, 2].mean(), atol=1e-6)  # flat: every contact on the sole plane


# ---------------------------------------------------------------------- rules with known answers
def test_box_and_cylinder_rules():
    eye, origin = np.eye(3), np.zeros(3)
    (rod,) = capsules_for_box(np.array([0.05, 0.2, 0.02]), origin, eye)
    assert rod.type == G.mjGEOM_CAPSULE
    radius = np.sqrt(0.05 * 0.02)
    np.testing.assert_allclose(rod.size[:2], [radius, 0.2 - radius])  # ends where the box ends
    np.testing.assert_allclose(np.abs(rod.rot[:, 2]), [0, 1, 0])  # along the longest axis
    assert np.linalg.det(rod.rot) == pytest.approx(1.0)
    (ball,) = capsules_for_box(np.array([0.06, 0.05, 0.055]), origin, eye)
    assert ball.type == G.mjGEOM_SPHERE
    assert ball.size[0] == pytest.approx(np.cbrt(0.06 * 0.05 * 0.055))
    # a cylinder counts as the box (R, R, h): a long one becomes a capsule of its radius along its axis
    (arm,) = capsules_for_box(box_half_sizes(G.mjGEOM_CYLINDER, np.array([0.03, 0.0875, 0])), origin, eye)
    np.testing.assert_allclose(arm.size[:2], [0.03, 0.0575])
    np.testing.assert_allclose(np.abs(arm.rot[:, 2]), [0, 0, 1])


def test_sole_rule_on_a_tilted_box():
    """A sole box rotated in its body: the rows lie on the face that looks down, span the long side and reach
    the long edges; every capsule's lowest point is on the sole plane."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, [0.0, 0.0, 0.3], "xyz")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    half, pos = np.array([0.11, 0.05, 0.015]), np.array([0.01, 0.0, -0.02])
    prims = capsules_for_box(half, pos, rot, sole_down=np.array([0.0, 0.0, -1.0]))
    assert len(prims) == FOOT_ROWS and all(p.type == G.mjGEOM_CAPSULE for p in prims)
    ends = []
    for p in prims:
        assert p.size[0] == FOOT_CAPSULE_RADIUS and p.size[1] == pytest.approx(0.11)
        axis = p.rot[:, 2]
        np.testing.assert_allclose(abs(axis @ rot[:, 0]), 1.0, atol=1e-12)
        for s in (-1, 1):
            ends.append(p.pos + s * p.size[1] * axis - [0, 0, p.size[0]])
    local = (np.array(ends) - pos) @ rot  # in the box frame
    np.testing.assert_allclose(local[:, 2], -0.015, atol=1e-12)
    np.testing.assert_allclose([local[:, 0].min(), local[:, 0].max()], [-0.11, 0.11], atol=1e-12)
    np.testing.assert_allclose([local[:, 1].min(), local[:, 1].max()], [-0.05, 0.05], atol=1e-12)


def test_report_lists_the_conversions(robot, monkeypatch):
    g1 = simplify_collisions(robot.mjcf_path, shapes="capsules", feet=foot_bodies(robot)).report
    assert g1.shapes == "capsules" and len(g1.converted) == 15 and not any(c.foot for c in g1.converted)
    assert g1.geom_types_after == {"capsule": 21, "sphere": 15}
    assert "collider style 'capsules': 15 boxes/cylinders replaced (0 foot soles)" in g1.format()
    fitted = simplify_collisions(robot.mjcf_path).report
    assert fitted.shapes == "fitted" and fitted.converted == [] and "collider style" not in fitted.format()
    t1 = _load("booster-t1", monkeypatch)
    report = simplify_collisions(t1.mjcf_path, shapes="capsules", feet=foot_bodies(t1)).report
    soles = [c for c in report.converted if c.foot]
    assert [c.body for c in soles] == list(foot_bodies(t1))
    assert all(c.before == "box" and c.after == ("capsule",) * FOOT_ROWS for c in soles)


def test_unknown_style_and_unknown_foot_are_errors(robot):
    with pytest.raises(ConfigError, match=r"unknown collider style .boxes.; choose one of fitted, capsules"):
        simplify_collisions(robot.mjcf_path, shapes="boxes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="not_a_body"):
        simplify_collisions(robot.mjcf_path, shapes="capsules", feet=("not_a_body",))


# ---------------------------------------------------------------------- MuJoCo C vs MuJoCo-Warp (CPU)
WORLDS = 4


@pytest.fixture(scope="module")
def warp_pair(robot, capsule_sim):
    pytest.importorskip("mujoco_warp")
    os.environ.setdefault("WARP_CACHE_PATH", str(Path.home() / ".cache" / "ufo" / "warp"))
    import warp as wp

    wp.config.cpu_compiler_flags = "-march=native"  # as tests/test_sim_backends.py
    spec = importlib.util.spec_from_file_location("sim_throughput", ROOT / "benchmarks" / "sim_throughput.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from ufo_core.sim.cpu import MujocoCpuBackend
    from ufo_core.sim.warp import MujocoWarpBackend

    return bench, MujocoCpuBackend(capsule_sim, WORLDS, threads=2), MujocoWarpBackend(capsule_sim, WORLDS,
                                                                                       device="cpu")


@pytest.mark.parametrize("kind", ["standing", "contact", "lying", "motion"])
def test_capsule_model_one_control_step_matches_cpu(robot, capsule_sim, warp_pair, kind):
    if kind == "motion" and not CLIP.exists():
        pytest.skip(f"no LAFAN1 G1 clip at {CLIP}")
    bench, cpu, gpu = warp_pair
    qpos, qvel = bench.states(kind, robot, capsule_sim, WORLDS, clip=CLIP)
    target = bench.pd_targets(robot, 1, WORLDS, 0.1)[0]
    joint, root = bench.step_errors(cpu, gpu, robot, qpos, qvel, target)
    assert joint.max() <= bench.STEP_JOINT_TOL, f"{kind}: joint errors {joint.tolist()} rad"
    assert root.max() <= bench.STEP_ROOT_TOL, f"{kind}: root errors {root.tolist()} m"
    gpu.check()


# ---------------------------------------------------------------------- helpers
def _foot_geoms(model: mujoco.MjModel, foot: str) -> list[int]:
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot)
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]


def _sole_contacts(model: mujoco.MjModel, feet: tuple[str, ...], foot: str, depth: float = 1e-3) -> np.ndarray:
    """Positions (foot frame) of MuJoCo's floor contacts on `foot`'s geoms, with the robot at qpos0 (feet
    flat on all robots tested here) lowered until the lowest geom of `feet` is `depth` into the floor."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    floor = next(g for g in range(model.ngeom) if model.geom_type[g] == G.mjGEOM_PLANE)
    gap = min(mujoco.mj_geomDistance(model, data, floor, g, 1.0, None) for f in feet for g in _foot_geoms(model, f))
    data.qpos[2] -= gap + depth
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot)
    mine = set(_foot_geoms(model, foot))
    points = [c.pos for c in data.contact[: data.ncon] if {c.geom1, c.geom2} & mine and floor in (c.geom1, c.geom2)]
    assert points, f"no floor contact on {foot}"
    return (np.array(points) - data.xpos[body]) @ data.xmat[body].reshape(3, 3)

