"""Synthetic default motions on two real robots (Unitree G1 and Booster K1): the clips are well formed, stay
inside the joint limits, keep the feet on the ground, really do what their names say, are smooth and come
out the same on every call. Every property is measured here with forward kinematics, not read back from the
synthesiser's own targets."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from ufo_robots.g1 import g1_spec

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import BodyTrajectory, forward_kinematics
from ufo_core.motion.synth import (
    DEFAULT_MOTION_NAMES,
    SQUAT_DEPTH,
    synthesize_default_motions,
    synthesize_motion,
)
from ufo_core.robot import JointSpec, KeyBodies, MjcfSource, RobotSpec
from ufo_core.robot.model import RobotModel

FPS, SECONDS = 50.0, 4.0
CM = 0.01
# Booster K1 (BSD-3-Clause, Booster Robotics) as shared with this workspace; no spec class ships it yet.
K1_CANDIDATES = [Path(__file__).resolve().parents[1] / "shared/robots/booster_k1/K1_22dof.xml",
                 Path("/work/shared/robots/booster_k1/K1_22dof.xml")]
# A standing pose with bent knees and the arms hanging at the sides (the XML's zero pose has straight legs
# and the arms stretched sideways); names without the XML's leading "A"s.
K1_DEFAULTS = {"Left_Shoulder_Roll": -1.3, "Right_Shoulder_Roll": 1.3, "Left_Elbow_Yaw": -0.3,
               "Right_Elbow_Yaw": 0.3, "Left_Hip_Pitch": -0.2, "Right_Hip_Pitch": -0.2,
               "Left_Knee_Pitch": 0.4, "Right_Knee_Pitch": 0.4, "Left_Ankle_Pitch": -0.2,
               "Right_Ankle_Pitch": -0.2}


def k1_robot() -> RobotModel:
    """A K1 spec from the MJCF alone: joints in actuator order, armature and torque limits from the XML, a
    velocity limit of 20 rad/s, and the standing height measured from the default pose."""
    path = next((p for p in K1_CANDIDATES if p.is_file()), None)
    if path is None:
        pytest.skip("Booster K1 MJCF not found in shared/robots/booster_k1")
    model = mujoco.MjModel.from_xml_path(str(path))
    joints = []
    for actuator in range(model.nu):
        joint = int(model.actuator_trnid[actuator, 0])
        name, armature = model.joint(joint).name, float(model.dof_armature[model.jnt_dofadr[joint]])
        joints.append(JointSpec(name=name, default_pos=K1_DEFAULTS.get(name.lstrip("A"), 0.0),
                                effort_limit=float(model.actuator_forcerange[actuator, 1]),
                                velocity_limit=20.0, armature=armature))
    feet = ["left_foot_link", "right_foot_link"]
    spec = RobotSpec(name="k1", mjcf=MjcfSource(path=str(path)), root_joint="world_joint", joints=joints,
                     key_bodies=KeyBodies(root="Trunk", torso="Trunk", head="Head_2", left_foot=feet[0],
                                          right_foot=feet[1], left_hand="left_hand_link",
                                          right_hand="right_hand_link"),
                     contact_bodies=feet, standing_height=0.6)
    draft = RobotModel.load(spec, model=model)
    lowest = forward_kinematics(draft, _still_clip(draft)).lowest_foot_z[0]
    return RobotModel.load(spec.model_copy(update={"standing_height": 0.6 - float(lowest)}), model=model)


def _still_clip(robot: RobotModel) -> MotionClip:
    qpos = robot.default_qpos()
    return MotionClip(name="default", source="test", fps=FPS, root_pos=qpos[None, :3],
                      root_quat=qpos[None, 3:7], joint_pos=qpos[None, robot.qpos_addr])


@pytest.fixture(scope="module", params=["g1", "k1"])
def robot(request) -> RobotModel:
    return RobotModel.load(g1_spec()) if request.param == "g1" else k1_robot()


@pytest.fixture(scope="module")
def clips(robot) -> dict[str, MotionClip]:
    return {clip.name: clip for clip in synthesize_default_motions(robot, fps=FPS, seconds=SECONDS)}


@pytest.fixture(scope="module")
def fk(robot, clips) -> dict[str, BodyTrajectory]:
    return {name: forward_kinematics(robot, clip) for name, clip in clips.items()}


def body(robot: RobotModel, trajectory: BodyTrajectory, role: str) -> np.ndarray:
    """(T, 3) world positions of a key body by role."""
    return trajectory.pos[:, robot.body_index(getattr(robot.spec.key_bodies, role))]


def foot_lowest(robot: RobotModel, clip: MotionClip, role: str) -> np.ndarray:
    """Lowest point of one foot's collision geometry per frame: the same robot with both foot roles naming
    that foot, so `lowest_foot_z` covers that foot alone."""
    keys = robot.spec.key_bodies
    foot = getattr(keys, role)
    spec = robot.spec.model_copy(update={"key_bodies": keys.model_copy(update={"left_foot": foot,
                                                                               "right_foot": foot})})
    return forward_kinematics(RobotModel(spec=spec, model=robot.model, mjcf_path=robot.mjcf_path),
                              clip).lowest_foot_z


# ---------------------------------------------------------------------------------------------- well formed
def test_six_named_synthetic_clips_of_the_right_shape(robot, clips):
    assert list(clips) == list(DEFAULT_MOTION_NAMES)
    assert len(clips) == 6 and all(name.startswith("synthetic/") for name in clips)
    frames = round(SECONDS * FPS) + 1
    for clip in clips.values():
        assert clip.synthetic and clip.fps == FPS and clip.num_frames == frames
        assert clip.joint_pos.shape == (frames, robot.spec.num_joints)
        assert clip.root_pos.shape == (frames, 3) and clip.root_quat.shape == (frames, 4)
        for array in (clip.root_pos, clip.root_quat, clip.joint_pos):
            assert np.all(np.isfinite(array))
        np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0, atol=1e-9)


def test_joint_positions_inside_limits(robot, clips):
    lower, upper = robot.joint_limits.T
    for name, clip in clips.items():
        assert np.all(clip.joint_pos >= lower - 1e-9) and np.all(clip.joint_pos <= upper + 1e-9), name


def test_clips_start_in_the_default_pose(robot, clips):
    for name, clip in clips.items():
        np.testing.assert_allclose(clip.joint_pos[0], robot.spec.default_pos, atol=1e-3, err_msg=name)


# ------------------------------------------------------------------------------------------ ground contact
def test_feet_stay_on_the_ground(robot, clips):
    """Both feet touch z = 0 (within 1 cm) whenever neither is lifted, and no foot ever sinks below -1 cm."""
    for name, clip in clips.items():
        left, right = foot_lowest(robot, clip, "left_foot"), foot_lowest(robot, clip, "right_foot")
        assert min(left.min(), right.min()) > -CM, name
        if name == "synthetic/step_in_place":
            double = (left < CM) & (right < CM)
            assert double.mean() > 0.3 and double[0] and double[-1]
            assert np.all(np.minimum(left, right) < CM)  # a stance foot is always down
        else:
            assert np.abs(left).max() < CM and np.abs(right).max() < CM, name


def test_feet_do_not_slide_except_the_lifted_foot(robot, fk):
    for name in DEFAULT_MOTION_NAMES:
        for role in ("left_foot", "right_foot"):
            foot = body(robot, fk[name], role)
            moved = foot - foot[0]
            assert np.abs(moved[:, :2]).max() < CM, (name, role)
            if name != "synthetic/step_in_place":
                assert np.abs(moved[:, 2]).max() < CM, (name, role)


# ---------------------------------------------------------------------------------------------- the motions
def test_squat_lowers_the_root_by_the_intended_fraction(robot, clips, fk):
    trajectory = fk["synthetic/squat"]
    root = body(robot, trajectory, "root")[:, 2]
    height = root - trajectory.lowest_foot_z  # root above the lowest foot point
    drop = height[0] - height.min()
    assert abs(drop - SQUAT_DEPTH * height[0]) < 0.005
    assert 0.12 <= drop / height[0] <= 0.15
    assert abs(height[-1] - height[0]) < 0.005  # and back up


def test_step_in_place_lifts_each_foot_and_puts_it_back(robot, clips, fk):
    clip, trajectory = clips["synthetic/step_in_place"], fk["synthetic/step_in_place"]
    root = body(robot, trajectory, "root")
    for role, other in (("left_foot", "right_foot"), ("right_foot", "left_foot")):
        lowest = foot_lowest(robot, clip, role)
        foot = body(robot, trajectory, role)
        assert lowest.max() >= 0.02 and (foot[:, 2] - foot[0, 2]).max() >= 0.02, role
        np.testing.assert_allclose(foot[-1], foot[0], atol=0.002)
        top = int(np.argmax(lowest))  # at the highest lift the root is over the other foot
        stance = body(robot, trajectory, other)[top]
        start_gap = abs(stance[1] - root[0, 1])
        assert abs(stance[1] - root[top, 1]) < 0.5 * start_gap, role


def test_arm_raise_lifts_both_hands_and_brings_them_back(robot, clips, fk):
    trajectory = fk["synthetic/arm_raise"]
    for role in ("left_hand", "right_hand"):
        hand = body(robot, trajectory, role)
        assert (hand[:, 2] - hand[0, 2]).max() > 0.25 * robot.spec.standing_height, role
        assert np.linalg.norm(hand[-1] - hand[0]) < CM, role


def test_wave_raises_a_hand_above_the_head_and_moves_it_sideways(robot, fk):
    trajectory = fk["synthetic/wave"]
    head = body(robot, trajectory, "head")
    hand = body(robot, trajectory, "right_hand")
    above = hand[:, 2] > head[:, 2]
    assert above.any()
    assert np.ptp(hand[above, 1]) > 0.05  # side to side while up


def test_torso_twist_turns_the_torso_with_feet_and_root_fixed(robot, fk):
    trajectory = fk["synthetic/torso_twist"]
    torso = trajectory.quat[:, robot.body_index(robot.spec.key_bodies.torso)]
    turned = np.abs(np.angle(np.exp(1j * (rotations.yaw(torso) - rotations.yaw(torso[0])))))
    if robot.spec.name == "g1":  # K1 has no waist: its root turns instead, as far as the legs allow
        assert turned.max() >= 0.25
    for role in ("left_foot", "right_foot", "root"):
        position = body(robot, trajectory, role)
        assert np.abs(position - position[0]).max() < CM, role


# --------------------------------------------------------------------------------------- smooth, repeatable
def test_motion_is_smooth(robot, clips):
    for name, clip in clips.items():
        step = np.abs(np.diff(clip.joint_pos, axis=0)).max()
        assert step < 0.15, name  # radians per frame at 50 fps: no IK branch jumps
        assert np.all(np.abs(clip.joint_vel()) < robot.spec.velocity_limit), name
        assert np.abs(np.diff(clip.root_pos, axis=0)).max() < 0.01, name
        assert np.all(np.isfinite(clip.root_ang_vel())) and np.abs(clip.root_ang_vel()).max() < 3.0, name


def test_same_output_every_call(robot, clips):
    again = synthesize_default_motions(robot, fps=FPS, seconds=SECONDS)
    for clip in again:
        first = clips[clip.name]
        for field in ("root_pos", "root_quat", "joint_pos"):
            assert np.array_equal(getattr(clip, field), getattr(first, field)), (clip.name, field)


def test_single_clip_at_another_rate():
    robot = RobotModel.load(g1_spec())
    clip = synthesize_motion(robot, "squat", fps=30.0, seconds=2.0)
    assert clip.name == "synthetic/squat" and clip.fps == 30.0 and clip.num_frames == 61
    assert abs(forward_kinematics(robot, clip).lowest_foot_z).max() < 1e-9
    with pytest.raises(ValueError, match="unknown synthetic motion"):
        synthesize_motion(robot, "backflip")
