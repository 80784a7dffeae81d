"""Robot bring-up from an MJCF: inspection, drafted specs on G1, K1 and small synthetic models."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ufo_core.errors import ConfigError
from ufo_core.robot import RobotSpec
from ufo_core.robot.draft import (
    GAIN_TEMPLATE,
    PLACEHOLDER_EFFORT,
    draft_spec,
    format_summary,
    inspect_model,
    write_draft,
)
from ufo_core.robot.model import RobotModel

K1_PATH = Path("/work/shared/robots/booster_k1/K1_22dof.xml")
K1_JOINTS = [
    "AAHead_yaw", "Head_pitch", "ALeft_Shoulder_Pitch", "Left_Shoulder_Roll", "Left_Elbow_Pitch",
    "Left_Elbow_Yaw", "ARight_Shoulder_Pitch", "Right_Shoulder_Roll", "Right_Elbow_Pitch", "Right_Elbow_Yaw",
    "Left_Hip_Pitch", "Left_Hip_Roll", "Left_Hip_Yaw", "Left_Knee_Pitch", "Left_Ankle_Pitch",
    "Left_Ankle_Roll", "Right_Hip_Pitch", "Right_Hip_Roll", "Right_Hip_Yaw", "Right_Knee_Pitch",
    "Right_Ankle_Pitch", "Right_Ankle_Roll",
]


@pytest.fixture(scope="module")
def g1_path() -> Path:
    from ufo_robots.g1 import g1_spec

    try:
        return g1_spec().mjcf.resolve()
    except ConfigError as exc:
        pytest.skip(f"G1 MJCF not available: {exc}")


@pytest.fixture(scope="module")
def g1_draft(g1_path) -> tuple[RobotSpec, list[str]]:
    return draft_spec(g1_path, "g1-draft")


@pytest.fixture(scope="module")
def k1_draft() -> tuple[RobotSpec, list[str]]:
    if not K1_PATH.is_file():
        pytest.skip(f"{K1_PATH} not present")
    return draft_spec(K1_PATH, "k1")


def test_g1_draft(g1_draft, g1_path):
    from ufo_robots.g1 import g1_spec

    spec, warnings = g1_draft
    assert spec.review_status == "draft"
    assert spec.joint_names == g1_spec().joint_names  # the reviewed spec uses the XML order too
    assert spec.num_joints == 29
    kb = spec.key_bodies
    assert (kb.root, kb.torso) == ("pelvis", "torso_link")
    assert (kb.left_foot, kb.right_foot) == ("left_ankle_roll_link", "right_ankle_roll_link")
    # the rubber hands are geoms of the wrist yaw links, the most distal hand-like bodies
    assert (kb.left_hand, kb.right_hand) == ("left_wrist_yaw_link", "right_wrist_yaw_link")
    assert spec.extended(kb.head).parent == "torso_link"
    assert any("no head or neck body" in w for w in warnings)
    assert spec.contact_bodies == ["left_ankle_roll_link", "right_ankle_roll_link"]
    assert {"pelvis", "left_hip_pitch_link", "right_shoulder_roll_link"} <= set(spec.undesired_contact_bodies)
    assert spec.ankle_roll_joints == ["left_ankle_roll_joint", "right_ankle_roll_joint"]

    assert all(j.armature == pytest.approx(0.01) and j.kp is None for j in spec.joints)
    np.testing.assert_allclose(spec.kp, 0.01 * (2 * math.pi * 10) ** 2)
    effort = dict(zip(spec.joint_names, spec.effort_limit, strict=True))
    assert (effort["left_hip_pitch_joint"], effort["left_knee_joint"], effort["left_wrist_yaw_joint"]) == (
        88.0, 139.0, 5.0)  # from the joints' actuatorfrcrange: G1's position actuators have no forcerange
    assert any("velocity_limit is a placeholder" in w for w in warnings)

    model = mujoco.MjModel.from_xml_path(str(g1_path))
    stand = model.key("stand")
    assert spec.standing_height == pytest.approx(stand.qpos[2])
    np.testing.assert_allclose(spec.default_pos, stand.qpos[7:])
    robot = RobotModel.load(spec)
    assert robot.control_order_matches_model


def test_k1_draft(k1_draft):
    spec, warnings = k1_draft
    assert spec.joint_names == K1_JOINTS
    kb = spec.key_bodies
    assert (kb.root, kb.torso, kb.head) == ("Trunk", "Trunk", "Head_2")
    assert (kb.left_foot, kb.right_foot) == ("left_foot_link", "right_foot_link")
    assert (kb.left_hand, kb.right_hand) == ("left_hand_link", "right_hand_link")
    assert spec.extended_bodies == []
    assert spec.ankle_roll_joints == ["Left_Ankle_Roll", "Right_Ankle_Roll"]
    effort = dict(zip(spec.joint_names, spec.effort_limit, strict=True))
    assert (effort["AAHead_yaw"], effort["Left_Hip_Pitch"], effort["Right_Knee_Pitch"]) == (6.0, 30.0, 40.0)
    armature = {j.name: j.armature for j in spec.joints}
    assert armature["Left_Knee_Pitch"] == pytest.approx(0.095625)
    assert any("no keyframe" in w for w in warnings)

    # the FK-derived standing height puts the lowest corner of the foot boxes on the ground
    robot = RobotModel.load(spec)
    m = robot.model
    data = mujoco.MjData(m)
    data.qpos[:] = robot.default_qpos()
    mujoco.mj_kinematics(m, data)
    foot_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in spec.contact_bodies]
    boxes = [g for g in range(m.ngeom)
             if m.geom_bodyid[g] in foot_ids and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    assert len(boxes) == 2
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    world = [data.geom_xpos[g] + (corners * m.geom_size[g]) @ data.geom_xmat[g].reshape(3, 3).T
             for g in boxes]
    lowest = min(w[:, 2].min() for w in world)
    assert lowest == pytest.approx(0.0, abs=1e-9)


def test_yaml_round_trip(g1_draft, tmp_path):
    spec, warnings = g1_draft
    path = write_draft(spec, warnings, tmp_path / "robots" / "g1_draft.yaml")
    text = path.read_text()
    assert text.startswith("# Draft RobotSpec 'g1-draft'")
    header = [line for line in text.splitlines() if line.startswith("#")]
    assert all(any(w.splitlines()[0] in line for line in header) for w in warnings)
    assert RobotSpec.load(path) == spec


def test_inspect_and_format(g1_path):
    summary = inspect_model(g1_path)
    assert summary.counts["nu"] == 29 and summary.counts["joints"] == 30
    assert summary.keyframes == ["stand"]
    assert summary.actuators[0].kind == "position" and summary.actuators[0].joint == "left_hip_pitch_joint"
    assert summary.joints[1].actuator_force_range == (-88.0, 88.0)
    visual = [g for g in summary.geoms if g.contype == 0 and g.conaffinity == 0]
    assert visual and all(g.default_class == "visual" for g in visual)
    text = format_summary(summary)
    assert "left_ankle_roll_link" in text and "actuators (29)" in text


# ---------------------------------------------------------------------- synthetic models
def _write(tmp_path: Path, body: str, extra: str = "") -> Path:
    path = tmp_path / "robot.xml"
    path.write_text(f'<mujoco><compiler angle="radian"/><worldbody>{body}</worldbody>{extra}</mujoco>')
    return path


def _side(prefix: str, y: float) -> str:
    """A leg (hip, knee with a limited range excluding 0, foot sphere) and an arm with a two-finger hand."""
    return f"""
      <body name="{prefix}hip" pos="0 {y} -0.1">
        <joint name="{prefix}hip_pitch" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
        <body name="{prefix}knee" pos="0 0 -0.3">
          <joint name="{prefix}knee_joint" axis="0 1 0" range="0.2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.025"/>
          <body name="{prefix}Foot" pos="0 0 -0.3">
            <joint name="{prefix}ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
            <geom type="sphere" size="0.04" pos="0 0 -0.02"/>
            <geom type="sphere" size="0.2" pos="0 0 -0.2" contype="0" conaffinity="0"/>
          </body>
        </body>
      </body>
      <body name="{prefix}shoulder" pos="0 {2 * y} 0.3">
        <joint name="{prefix}shoulder_joint" axis="0 1 0"/>
        <geom type="sphere" size="0.03"/>
        <body name="{prefix}hand" pos="0 0 -0.4">
          <joint name="{prefix}wrist_joint" axis="0 0 1"/>
          <geom type="sphere" size="0.02"/>
          <body name="{prefix}hand_finger1" pos="0.02 0 -0.05"><geom type="sphere" size="0.01"/></body>
          <body name="{prefix}hand_finger2" pos="-0.02 0 -0.05"><geom type="sphere" size="0.01"/></body>
        </body>
      </body>"""


def _humanoid(free: bool = True) -> str:
    return f"""
    <body name="base" pos="0 0 2">
      {'<freejoint name="root"/>' if free else ''}
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="Chest" pos="0 0 0.2">
        <joint name="spine" axis="0 0 1"/><geom type="sphere" size="0.1"/>
      </body>
      {_side("L_", 0.1)}
      {_side("right_", -0.1)}
    </body>"""


def test_synthetic_without_actuators_or_armature(tmp_path):
    spec, warnings = draft_spec(_write(tmp_path, _humanoid()), "toy")
    assert spec.joint_names == ["spine", "L_hip_pitch", "L_knee_joint", "L_ankle_roll", "L_shoulder_joint",
                                "L_wrist_joint", "right_hip_pitch", "right_knee_joint", "right_ankle_roll",
                                "right_shoulder_joint", "right_wrist_joint"]
    assert any("no actuators" in w for w in warnings)
    assert any("effort_limit is a placeholder" in w for w in warnings)
    assert np.all(spec.effort_limit == PLACEHOLDER_EFFORT)
    gains = {keys[0]: kp_kd for keys, kp_kd in GAIN_TEMPLATE}
    by_name = {j.name: j for j in spec.joints}
    assert (by_name["L_ankle_roll"].kp, by_name["L_ankle_roll"].kd) == gains["ankle"]
    assert (by_name["right_hip_pitch"].kp, by_name["right_hip_pitch"].kd) == gains["hip"]
    assert any("armature is 0" in w for w in warnings)
    assert by_name["L_knee_joint"].default_pos == pytest.approx(0.2)  # qpos0 = 0 clamped into [0.2, 2]

    kb = spec.key_bodies
    assert (kb.root, kb.torso) == ("base", "Chest")
    assert (kb.left_foot, kb.right_foot) == ("L_Foot", "right_Foot")
    assert (kb.left_hand, kb.right_hand) == ("L_hand", "right_hand")  # the fingers' common ancestor
    assert spec.extended_bodies[0].parent == "Chest"
    assert spec.ankle_roll_joints == ["L_ankle_roll", "right_ankle_roll"]
    assert set(spec.undesired_contact_bodies) == {"L_hip", "right_hip", "L_shoulder", "right_shoulder"}

    # FK: the knee is bent 0.2 rad, so the foot sphere (the collider; the big sphere is visual only) has its
    # lowest point 0.1 + 0.3 + (0.3 + 0.02)·cos(0.2) + 0.04 below the root
    expected = 0.1 + 0.3 + 0.32 * math.cos(0.2) + 0.04
    assert spec.standing_height == pytest.approx(expected, abs=1e-9)
    RobotModel.load(spec)


def test_synthetic_actuated_subset_and_motor_effort(tmp_path):
    actuators = """<actuator>
      <motor joint="L_knee_joint" ctrlrange="-1 1" gear="30"/>
      <motor joint="right_knee_joint" ctrlrange="-1 1" gear="30" forcerange="-20 20"/>
    </actuator>
    <keyframe><key name="Home" qpos="0 0 1.5 1 0 0 0 0 0 0.5 0 0 0 0 0.7 0 0 0"/></keyframe>"""
    spec, warnings = draft_spec(_write(tmp_path, _humanoid(), actuators), "toy")
    assert spec.joint_names == ["L_knee_joint", "right_knee_joint"]
    assert list(spec.effort_limit) == [30.0, 20.0]  # ctrlrange × gear; forcerange wins when given
    assert list(spec.default_pos) == [0.5, 0.7]
    assert spec.standing_height == 1.5
    assert any("without an actuator" in w for w in warnings)


def test_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="free joint"):
        draft_spec(_write(tmp_path, _humanoid(free=False)), "toy")
    with pytest.raises(ConfigError, match="not a valid robot name"):
        draft_spec(_write(tmp_path, _humanoid()), "Toy Robot")
    with pytest.raises(ConfigError, match="not found"):
        inspect_model(tmp_path / "missing.xml")
