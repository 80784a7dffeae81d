"""Booster K1 spec against the manufacturer's MJCF as shared with this workspace (skipped where it is absent):
the spec validates and matches the XML, the default pose stands flat on the ground, the training model builds
without meshes, the MimicKit K1 clip imports, the synthetic motions keep the feet down, the environment
steps, and K1_DOWNLOAD pins exactly the shared files."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from ufo_robots.k1 import K1_DOWNLOAD, k1_spec

from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import forward_kinematics
from ufo_core.motion.library import import_file
from ufo_core.motion.readers import PickleSource
from ufo_core.motion.readers.safe_pickle import safe_loads
from ufo_core.motion.synth import synthesize_default_motions
from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import build_sim_model

SHARED = Path(__file__).resolve().parents[3].parent / "shared"
K1_DIR = SHARED / "robots" / "booster_k1"
K1_CLIP = SHARED / "data" / "motions" / "mimickit_k1" / "k1_roundkick_mix_aligned_clamp.pkl"
needs_k1 = pytest.mark.skipif(not (K1_DIR / "K1_22dof.xml").is_file(), reason="needs the Booster K1 model in "
                              "../shared/robots/booster_k1 (README.md, Tests)")
pytestmark = needs_k1
MM = 1e-3
# Column order of the clip (MimicKit's K1_serial.xml): the XML's joints without the leading A / AA.
CLIP_JOINTS = ["Head_yaw", "Head_pitch", "Left_Shoulder_Pitch", "Left_Shoulder_Roll", "Left_Elbow_Pitch",
               "Left_Elbow_Yaw", "Right_Shoulder_Pitch", "Right_Shoulder_Roll", "Right_Elbow_Pitch",
               "Right_Elbow_Yaw", "Left_Hip_Pitch", "Left_Hip_Roll", "Left_Hip_Yaw", "Left_Knee_Pitch",
               "Left_Ankle_Pitch", "Left_Ankle_Roll", "Right_Hip_Pitch", "Right_Hip_Roll", "Right_Hip_Yaw",
               "Right_Knee_Pitch", "Right_Ankle_Pitch", "Right_Ankle_Roll"]


@pytest.fixture(scope="module")
def k1() -> RobotModel:
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("UFO_K1_MJCF", str(K1_DIR / "K1_22dof.xml"))
        return RobotModel.load(k1_spec())


def _default_clip(robot: RobotModel) -> MotionClip:
    qpos = robot.default_qpos()
    return MotionClip(name="default", source="test", fps=50.0, root_pos=qpos[None, :3], root_quat=qpos[None, 3:7],
                      joint_pos=qpos[None, robot.qpos_addr])


def test_joints_are_the_xml_joints_with_its_limits_and_armature(k1):
    m, spec = k1.model, k1.spec
    assert spec.num_joints == 22 and k1.control_order_matches_model
    for i, joint in enumerate(spec.joints):
        jid = int(k1.joint_ids[i])
        actuator = next(a for a in range(m.nu) if m.actuator_trnid[a, 0] == jid)
        assert m.actuator_forcerange[actuator, 1] == joint.effort_limit, joint.name
        assert m.dof_armature[m.jnt_dofadr[jid]] == pytest.approx(joint.armature), joint.name


def test_gains_and_action_scale_are_boosters(k1):
    spec = k1.spec
    kp = dict(zip(spec.joint_names, spec.kp, strict=True))
    kd = dict(zip(spec.joint_names, spec.kd, strict=True))
    scale = dict(zip(spec.joint_names, spec.action_scale, strict=True))
    assert kp["Left_Knee_Pitch"] == kp["Right_Hip_Pitch"] == 80 and kd["Left_Hip_Yaw"] == 2
    assert kp["Left_Ankle_Roll"] == 30 and kp["ALeft_Shoulder_Pitch"] == kp["AAHead_yaw"] == 4
    assert scale["Left_Knee_Pitch"] == pytest.approx(0.125) and scale["Right_Ankle_Pitch"] == pytest.approx(1 / 6)
    assert scale["Right_Elbow_Yaw"] == pytest.approx(0.875)


def test_default_pose_stands_with_the_soles_flat_on_the_ground(k1):
    d = mujoco.MjData(k1.model)
    d.qpos[:] = k1.default_qpos()
    mujoco.mj_kinematics(k1.model, d)
    for foot in ("left_foot_link", "right_foot_link"):
        sole_normal = d.xmat[k1.model.body(foot).id].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(sole_normal, [0.0, 0.0, 1.0], atol=1e-6)
    feet = forward_kinematics(k1, _default_clip(k1)).foot_z[0]
    assert np.all(np.abs(feet) < 2 * MM)


def test_training_model_has_no_mesh_colliders_and_steps(k1):
    sim = build_sim_model(k1)
    m = sim.model
    assert not any(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in range(m.ngeom))
    assert m.nu == 22 and set(sim.sensor_bodies) >= {"left_foot_link", "right_foot_link", "Trunk"}
    d = mujoco.MjData(m)
    d.qpos[:] = RobotModel(spec=k1.spec, model=m, mjcf_path=k1.mjcf_path).default_qpos()
    d.ctrl[:] = k1.spec.default_pos
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))


@pytest.mark.skipif(not K1_CLIP.is_file(), reason="needs the MimicKit K1 clip in "
                    "../shared/data/motions/mimickit_k1 (README.md, Tests)")
def test_mimickit_clip_imports_in_xml_order_with_feet_near_the_ground(k1):
    _, _, (imported,) = import_file(K1_CLIP, k1, source=PickleSource(), fps=None, control_hz=50.0, cache=None)
    report = imported.report
    assert (report.frames, report.fps) == (282, 30.0) and imported.clip.num_frames == 469
    assert report.limit_violation_pct == 0.0
    lowest = imported.bodies.lowest_foot_z
    assert abs(np.median(lowest)) < 0.02 and lowest.min() > -0.05  # measured: median -1.1 cm, min -3.7 cm
    assert imported.bodies.foot_z[:, 1].max() > 0.4  # the round kick lifts the right foot

    # The pickle has no joint names: its columns are the XML order. The asymmetric limits confirm it (a
    # left/right swap breaks them in about 12 % of the values), and the clip's names map through the aliases.
    frames = np.asarray(safe_loads(K1_CLIP.read_bytes())["frames"])[:, 6:]
    lower, upper = k1.joint_limits.T
    outside = lambda q: np.mean((q < lower - 1e-6) | (q > upper + 1e-6))  # noqa: E731
    swapped = np.r_[0:2, 6:10, 2:6, 16:22, 10:16]
    assert outside(frames) == 0.0 and outside(frames[:, swapped]) > 0.05
    assert [k1.spec.canonical_joint_name(n) for n in CLIP_JOINTS] == k1.spec.joint_names


def test_synthetic_motions_keep_the_feet_on_the_ground(k1):
    for clip in synthesize_default_motions(k1, fps=25.0, seconds=2.0):
        lowest = forward_kinematics(k1, clip).lowest_foot_z
        assert np.abs(lowest).max() < 0.01, clip.name


def test_environment_rollout_gives_finite_observations(k1):
    env = HumanoidEnv(k1, EnvConfig(num_envs=2, backend="mujoco", threads=2))
    obs = env.reset()
    generator = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = torch.rand((2, 22), generator=generator) * 0.2 - 0.1
        obs = env.step(action).obs
    for name, value in obs.items():
        assert torch.isfinite(value).all(), name


def test_download_pins_the_shared_files():
    assert K1_DOWNLOAD.mjcf == "K1_22dof.xml" and len(K1_DOWNLOAD.files) == 25
    assert K1_DOWNLOAD.base_url.endswith(f"/{K1_DOWNLOAD.commit}/robots/K1/")
    for file in K1_DOWNLOAD.files:
        data = (K1_DIR / file.path).read_bytes()
        assert (len(data), hashlib.sha256(data).hexdigest()) == (file.bytes, file.sha256), file.path
    meshes = {f"meshes/{m.get('file')}" for m in ET.parse(K1_DIR / K1_DOWNLOAD.mjcf).getroot().iter("mesh")}
    assert meshes == {f.path for f in K1_DOWNLOAD.files} - {K1_DOWNLOAD.mjcf}

