"""Foot skating in `ufo_core.motion.plausibility` (`foot_contacts`, `skating`, and `measure`'s check), against
truths known without the code under test:

- G1 standing in its default pose (feet on the ground by construction) and translated at a set velocity
  slides both feet at exactly that speed;
- a foot lifted off the ground and swinging, a robot gliding 1 cm above the ground, and a foot that only
  touches down for two frames have no stance, so no skating, whatever they move at;
- the real LAFAN1 G1 walk (../shared) skates little: mean 0.073 m/s, 95th percentile 0.152 m/s when measured.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tests.shared_data import shared_reason
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.plausibility import Thresholds, foot_contacts, measure, skating
from ufo_core.motion.readers import CsvSource
from ufo_core.motion.synth import synthesize_motion
from ufo_core.motion.validate import conform
from ufo_core.robot.model import RobotModel

FPS, FRAMES = 30.0, 60
WALK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions" / "lafan1_g1" / "walk1_subject1.csv"


def _held_pose(robot: RobotModel) -> MotionClip:
    """The grounded default pose (the first frame of the synthesised `stand`), held for FRAMES frames."""
    stand = synthesize_motion(robot, "stand", fps=FPS, seconds=1.0)
    return replace(stand, root_pos=np.repeat(stand.root_pos[:1], FRAMES, axis=0),
                   root_quat=np.repeat(stand.root_quat[:1], FRAMES, axis=0),
                   joint_pos=np.repeat(stand.joint_pos[:1], FRAMES, axis=0))


def _moved(clip: MotionClip, velocity: tuple[float, float, float], lift: float = 0.0) -> MotionClip:
    t = np.arange(clip.num_frames)[:, None] / clip.fps
    return replace(clip, root_pos=clip.root_pos + np.array(velocity) * t + [0.0, 0.0, lift])


def test_feet_sliding_on_the_ground_report_their_speed(robot: RobotModel):
    """Both feet on the ground, the whole robot moved at (0.15, −0.10) m/s: every interval is stance but the
    first and last (touch-down and lift-off are not counted), and every one slides at √(0.15² + 0.1²) m/s."""
    held = _held_pose(robot)
    assert np.abs(foot_contacts(robot, held).height).max() < 1e-6  # the pose stands on the ground
    still = skating(foot_contacts(robot, held), FPS)
    assert still.stance_pct == pytest.approx(100.0 * (FRAMES - 3) / (FRAMES - 1))
    assert still.p95_m_s < 1e-9 and still.slide_max_m < 1e-9
    slid = skating(foot_contacts(robot, _moved(held, (0.15, -0.10, 0.0))), FPS)
    speed = float(np.hypot(0.15, 0.10))
    assert slid.stance.sum() == 2 * (FRAMES - 3)
    np.testing.assert_allclose(slid.speed, speed, rtol=1e-9)
    assert slid.mean_m_s == pytest.approx(speed) and slid.p95_m_s == pytest.approx(speed)
    assert slid.slide_max_m == pytest.approx(speed * (FRAMES - 3) / FPS)
    result = measure(_moved(held, (0.5, 0.0, 0.0)), robot)
    assert result.skating_p95_m_s == pytest.approx(0.5)
    (failure,) = result.failures
    assert "planted feet slide" in failure and "0.500 m/s" in failure
    assert measure(_moved(held, (0.2, 0.0, 0.0)), robot).ok  # under the 0.3 m/s default
    assert not measure(_moved(held, (0.2, 0.0, 0.0)), robot, Thresholds(max_skating_m_s=0.1)).ok


def test_a_lifted_swinging_foot_is_not_in_stance(robot: RobotModel):
    """The left leg lifted (hip pitch −0.6 rad, knee 1.2 rad) and swung ±0.3 rad at 1 Hz while the right foot
    stays planted: the left foot is never in stance, the right one always is, and nothing skates."""
    clip = _held_pose(robot)
    names = robot.spec.joint_names
    joints = clip.joint_pos.copy()
    t = np.arange(FRAMES) / FPS
    joints[:, names.index("left_hip_pitch_joint")] = -0.6 + 0.3 * np.sin(2 * np.pi * t)
    joints[:, names.index("left_knee_joint")] = 1.2
    swung = replace(clip, joint_pos=joints)
    contacts = foot_contacts(robot, swung)
    assert contacts.height[:, 0].min() > 0.03 and np.abs(contacts.height[:, 1]).max() < 1e-6
    assert contacts.slip[:, 0].max() > 0.3  # the swinging foot moves fast
    result = skating(contacts, FPS)
    assert not result.stance[:, 0].any() and result.stance[:, 1].sum() == FRAMES - 3
    assert result.p95_m_s < 1e-9
    check = measure(swung, robot)
    assert check.skating_p95_m_s < 1e-9 and not any("slide" in f for f in check.failures)


def test_gliding_above_the_ground_and_brief_touches_are_not_stance(robot: RobotModel):
    """1 cm above the ground at 1 m/s: no stance (contact means within 5 mm). The same glide dipping onto the
    ground for two frames: a touch of one interval, shorter than a stance phase (0.1 s), so still none."""
    held = _held_pose(robot)
    glide = _moved(held, (1.0, 0.0, 0.0), lift=0.01)
    result = skating(foot_contacts(robot, glide), FPS)
    assert result.stance_pct == 0.0 and result.p95_m_s == 0.0 and result.mean_m_s == 0.0
    dip = glide.root_pos.copy()
    dip[30:32, 2] -= 0.01
    touch = skating(foot_contacts(robot, replace(glide, root_pos=dip)), FPS)
    assert not touch.stance.any()


@pytest.mark.skipif(not WALK.is_file(), reason=shared_reason("real LAFAN1 G1 clips", "data/motions/lafan1_g1"))
def test_recorded_lafan1_walk_skates_little(robot: RobotModel):
    """The whole LAFAN1 G1 walk1_subject1 (7,840 frames): its planted feet slide at 0.073 m/s on average and
    0.152 m/s at the 95th percentile (measured when this test was written), far under swing speeds (1–2.7 m/s
    for its feet passing within a centimetre of the ground) and under the 0.3 m/s threshold."""
    clip, _ = conform(CsvSource().read(WALK, robot.spec, fps=30.0)[0], robot)
    result = skating(foot_contacts(robot, clip), clip.fps)
    assert 5.0 < result.stance_pct < 50.0
    assert result.mean_m_s < 0.1 and result.p95_m_s < 0.2, (result.mean_m_s, result.p95_m_s)
