"""G1 spec against the reference's numbers (dossier 3.2) and the real Menagerie model."""

import mujoco
import numpy as np
import pytest
from ufo_robots.g1 import g1_spec

from ufo_core.robot.model import RobotModel


@pytest.fixture(scope="module")
def g1() -> RobotModel:
    return RobotModel.load(g1_spec())


def test_gains_follow_the_armature_rule_with_a_stiff_waist(g1):
    spec = g1.spec
    kp = dict(zip(spec.joint_names, spec.kp, strict=True))
    kd = dict(zip(spec.joint_names, spec.kd, strict=True))
    # reference values (Kp = J ω², Kd = 2 ζ J ω, ω = 2π·10, ζ = 2)
    assert kp["left_hip_pitch_joint"] == pytest.approx(99.098, abs=2e-3)
    assert kp["left_hip_yaw_joint"] == pytest.approx(40.179, abs=3e-3)
    assert kp["left_ankle_pitch_joint"] == pytest.approx(28.501, abs=3e-3)
    assert kp["left_shoulder_pitch_joint"] == pytest.approx(14.2506, abs=2e-3)
    assert kp["left_wrist_pitch_joint"] == pytest.approx(8.611, abs=2e-3)
    assert kd["left_knee_joint"] == pytest.approx(6.3088, abs=1e-3)
    assert kd["right_wrist_yaw_joint"] == pytest.approx(0.5482, abs=1e-3)
    assert kp["waist_yaw_joint"] == 300 and kd["waist_pitch_joint"] == 5


def test_action_scale_is_quarter_effort_over_kp(g1):
    scale = dict(zip(g1.spec.joint_names, g1.spec.action_scale, strict=True))
    expected = {"left_hip_pitch_joint": 0.3507, "left_hip_yaw_joint": 0.5475, "left_ankle_roll_joint": 0.4386,
                "waist_yaw_joint": 0.0733, "waist_roll_joint": 0.0417, "left_elbow_joint": 0.4386,
                "right_wrist_yaw_joint": 0.3890}
    for name, value in expected.items():
        assert scale[name] == pytest.approx(value, abs=2e-4), name


def test_control_order_is_the_model_order_and_head_is_extended(g1):
    assert g1.spec.num_joints == 29
    assert g1.control_order_matches_model
    assert len(g1.body_names) == 31 and g1.body_names[-1] == "head_link"


def test_default_pose_stands_on_the_ground(g1):
    m = g1.model
    d = mujoco.MjData(m)
    d.qpos[:] = g1.default_qpos()
    mujoco.mj_kinematics(m, d)
    feet = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    lowest = min(d.geom_xpos[g, 2] - m.geom_size[g, 0] for g in feet)
    assert abs(lowest) < 2e-3
    assert np.allclose(d.qpos[g1.qpos_addr][[0, 3, 4]], [-0.1, 0.3, -0.2])
