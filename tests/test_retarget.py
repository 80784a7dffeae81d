"""Retargeting between robots (`ufo_core.motion.retarget`, `ufo data retarget`) and the plausibility checks of
its output (`ufo_core.motion.plausibility`, `ufo data check`).

- G1 → G1 is the identity: the source joints come back (tolerances in the test).
- Planted feet: the old retargeter (`plant_feet=False`) drags K1's swing foot along the ground (95th
  percentile of stance sliding 1.76 m/s on 10 s of LAFAN1 walking); planting the source's stance feet brings it
  under the 0.3 m/s threshold and under the source clip's own sliding.
- G1 → Booster K1 of real LAFAN1 G1 clips (3 s slices from ../shared) passes the checks at their default
  thresholds (joints within 1e-3 rad of their limits, no foot more than 5 mm into the ground, median lowest
  foot point ≤ 3 cm, self-penetration ≤ 2 cm), with small keypoint errors, and trains TeCH `tiny` on the CPU.
- Bad input (unknown robot, wrong joint count, NaN) is a one-line error naming file, field and fix.

Without ../shared the identity test runs on the synthesised default motions and the K1 tests are skipped.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.shared_data import shared_reason
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.plausibility import Thresholds, measure
from ufo_core.motion.readers import CsvSource
from ufo_core.motion.retarget import retarget, skeleton
from ufo_core.motion.retarget_batch import read_sources
from ufo_core.motion.synth import synthesize_motion
from ufo_core.motion.validate import conform
from ufo_core.motion.writer import write_csv
from ufo_core.robot.model import RobotModel

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
LAFAN = SHARED / "data" / "motions" / "lafan1_g1"
K1_MJCF = SHARED / "robots" / "booster_k1" / "K1_22dof.xml"
needs_lafan = pytest.mark.skipif(not (LAFAN / "walk1_subject1.csv").is_file(),
                                 reason=shared_reason("real LAFAN1 G1 clips", "data/motions/lafan1_g1"))
needs_k1 = pytest.mark.skipif(not K1_MJCF.is_file(), reason=shared_reason("the Booster K1 model", "robots/booster_k1"))
#: (clip, first frame, frames) of the real slices: a walk and a run, 3 s each at 30 fps.
SLICES = (("walk1_subject1", 1000, 90), ("run1_subject2", 2000, 90))


def _ufo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "UFO_CACHE_DIR": str(cwd / "cache"), "UFO_K1_MJCF": str(K1_MJCF), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "ufo_core", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def _lafan_slice(robot: RobotModel, name: str, start: int, frames: int) -> MotionClip:
    raw = CsvSource().read(LAFAN / f"{name}.csv", robot.spec, fps=30.0)[0]
    clip, _ = conform(raw, robot)
    end = start + frames
    return replace(clip, root_pos=clip.root_pos[start:end], root_quat=clip.root_quat[start:end],
                   joint_pos=clip.joint_pos[start:end])


@pytest.fixture(scope="module")
def source_clip(robot: RobotModel) -> MotionClip:
    """3 s of LAFAN1 walking on G1, or the synthesised step in place without ../shared."""
    if (LAFAN / "walk1_subject1.csv").is_file():
        return _lafan_slice(robot, *SLICES[0])
    return synthesize_motion(robot, "step_in_place", fps=30.0, seconds=3.0)


def test_identity_reproduces_the_source_joints(robot: RobotModel, source_clip: MotionClip):
    """G1 → G1 with the feet following the source's (`plant_feet=False`): every keypoint target is where the
    source has it, so the IK must return the source pose. With collision avoidance off (the source's own arm-hip
    contacts would otherwise be pushed apart): joints within 0.005 rad on average and 0.05 rad at worst, legs
    within 0.01 rad, root within 1 mm horizontally; the root's height differs only by the grounding step
    (≤ 3 cm: recorded feet sink and float by that much). Planting the feet changes the source on purpose
    (test_planted_feet_do_not_slide)."""
    bones = skeleton(robot)
    result = retarget(source_clip, bones, bones, avoid_self_collision=False, plant_feet=False)
    error = np.abs(result.clip.joint_pos - source_clip.joint_pos)
    assert result.scale == 1.0 and result.relaxed_frames == 0
    assert error.mean() < 0.005 and error.max() < 0.05, (error.mean(), error.max())
    assert error[:, :12].max() < 0.01
    assert np.abs(result.clip.root_pos[:, :2] - source_clip.root_pos[:, :2]).max() < 1e-3
    assert np.abs(result.clip.root_pos[:, 2] - source_clip.root_pos[:, 2]).max() < 0.03
    assert max(float(e.max()) for e in result.keypoint_error.values()) < 0.01
    # collision avoidance on: what users run; it moves an arm only where the source penetrates
    guarded = retarget(source_clip, bones, bones, plant_feet=False)
    assert np.abs(guarded.clip.joint_pos - source_clip.joint_pos).mean() < 0.01


def test_skeleton_finds_knees_elbows_and_joint_centres(robot: RobotModel, monkeypatch):
    """The keypoints come from the kinematic tree, without per-robot tables: G1's knees and elbows are its
    knee and elbow links, K1's elbow is the joint on its forearm link (`left_hand_link`), and the hip and
    shoulder centres of both robots are mirror images."""
    g1 = skeleton(robot)
    names = {role: robot.model.body(p.body).name for role, p in g1.points.items()}
    assert names["left_knee"] == "left_knee_link" and names["right_elbow"] == "right_elbow_link"
    assert g1.wrists and g1.leg_length == pytest.approx(0.67, abs=0.02)
    if not K1_MJCF.is_file():
        return
    from ufo_core.registry import get_registry

    monkeypatch.setenv("UFO_K1_MJCF", str(K1_MJCF))
    k1_robot = RobotModel.load(get_registry().robot("booster-k1"))
    k1 = skeleton(k1_robot)
    k1_names = {role: k1_robot.model.body(p.body).name for role, p in k1.points.items()}
    assert k1_names["left_knee"] == "Left_Shank" and k1_names["left_elbow"] == "left_hand_link"
    assert not k1.wrists and k1.leg_length / g1.leg_length == pytest.approx(0.69, abs=0.02)
    for bones in (g1, k1):
        for joint in ("hip", "shoulder"):
            left, right = bones.pose_pos[f"left_{joint}"], bones.pose_pos[f"right_{joint}"]
            np.testing.assert_allclose(left, right * [1, -1, 1], atol=1e-3)


@needs_lafan
@needs_k1
def test_k1_forearm_stays_out_of_the_hip(robot: RobotModel, monkeypatch):
    """2 s of LAFAN1 walking where K1's forearms swing into its hips: without collision avoidance a forearm
    goes 3.2–3.3 cm into a hip (the right one with the feet following the source's ankles, the left one with
    them planted; 2.7 cm with mink's collision limit as it was, whose bound lets geoms close in on each other
    ~90 times faster than it should at 90 QP iterations per second). With the
    separating constraint no guarded pair ends a frame deeper than PENETRATION_TOLERANCE (1 mm), so the clip
    measures ≤ 1 mm of self-penetration, at a keypoint cost of about a centimetre on average."""
    from ufo_core.motion.retarget import PENETRATION_TOLERANCE
    from ufo_core.registry import get_registry

    monkeypatch.setenv("UFO_K1_MJCF", str(K1_MJCF))
    k1_robot = RobotModel.load(get_registry().robot("booster-k1"))
    g1, k1 = skeleton(robot), skeleton(k1_robot)
    clip = _lafan_slice(robot, "walk1_subject1", 3160, 60)
    naive = measure(retarget(clip, g1, k1, avoid_self_collision=False).clip, k1_robot)
    pair = naive.worst_geom_pair or ""
    assert naive.self_penetration_max_m > 0.025 and "hand_link" in pair and "Hip" in pair, naive
    result = retarget(clip, g1, k1)
    check = measure(result.clip, k1_robot)
    assert check.ok and check.self_penetration_max_m <= PENETRATION_TOLERANCE, check
    assert result.penetrating_frames == 0 and result.relaxed_frames == 0
    errors = np.stack(list(result.keypoint_error.values()))
    assert errors.mean() < 0.015 and errors.max() < 0.06, (errors.mean(), errors.max())


@needs_lafan
@needs_k1
def test_planted_feet_do_not_slide(robot: RobotModel, monkeypatch):
    """10 s of LAFAN1 walking to K1. Following the source's ankles (`plant_feet=False`, the retargeter before
    stance planting), K1's feet, larger for its legs than G1's, reach lower when pitched toe-down, so the swing
    foot became the lowest, was put on the ground and dragged: planted feet slide at 1.76 m/s at the 95th
    percentile and the clip fails the skating check. Planted (the default): under the 0.3 m/s threshold, on
    average less than the source's own feet slide on G1 (0.094 m/s), and the feet on their targets (< 1 mm)."""
    from ufo_core.motion.plausibility import foot_contacts, skating
    from ufo_core.registry import get_registry

    monkeypatch.setenv("UFO_K1_MJCF", str(K1_MJCF))
    k1_robot = RobotModel.load(get_registry().robot("booster-k1"))
    g1, k1 = skeleton(robot), skeleton(k1_robot)
    clip = _lafan_slice(robot, "walk1_subject1", 1000, 300)
    source = skating(foot_contacts(robot, clip), clip.fps)
    dragged = measure(retarget(clip, g1, k1, plant_feet=False).clip, k1_robot)
    assert dragged.skating_p95_m_s > 1.0 and any("planted feet slide" in f for f in dragged.failures), dragged
    result = retarget(clip, g1, k1)
    planted = measure(result.clip, k1_robot)
    assert planted.ok and planted.skating_p95_m_s < 0.3, planted
    assert planted.skating_mean_m_s < source.mean_m_s, (planted.skating_mean_m_s, source.mean_m_s)
    assert result.keypoint_error["left_foot"].mean() < 0.001 and result.keypoint_error["right_foot"].mean() < 0.001


def test_planted_offset_holds_a_sliding_foot_and_lets_go_in_swing():
    """A foot planted for frames 0–9 whose contact point slides at (0.6, 0) m/s, then swings for frames 10–13:
    the offset grows by 0.02 m a frame (0.6 m/s / 30 fps) from 0 at the landing frame, stops at MAX_SLIDE
    (0.1 m) from frame 5 on, returns linearly to 0 through the swing (4/5, 3/5, … of it), and starts again from
    0 at the next landing."""
    from ufo_core.motion.retarget import MAX_SLIDE, planted_offset

    assert MAX_SLIDE == 0.1
    stance = np.array([True] * 10 + [False] * 4 + [True] * 3)
    velocity = np.tile([0.6, 0.0], (len(stance) - 1, 1))
    offset = planted_offset(velocity, stance, 30.0)
    np.testing.assert_allclose(offset[:10, 0], [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.1, 0.1, 0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(offset[10:14, 0], 0.1 * np.array([4, 3, 2, 1]) / 5, atol=1e-12)
    np.testing.assert_allclose(offset[14:, 0], [0.0, 0.02, 0.04], atol=1e-12)
    assert np.all(offset[:, 1] == 0.0)


def test_source_stance_takes_in_a_landing_skid():
    """A source foot that lands 6 mm deep at 1.5 m/s and skids to rest over two frames is planted from the frame
    it is in the ground, not only once it is slower than STANCE_SPEED; one gliding 1 cm up at 0.1 m/s is planted
    (within CONTACT_HEIGHT), and one passing 1 cm up at 1 m/s is not."""
    from ufo_core.motion.plausibility import FootContacts
    from ufo_core.motion.retarget import source_stance

    height = np.array([0.05, 0.02, -0.006, -0.004, -0.002, 0.0, 0.0, 0.0])
    speed = np.array([3.0, 2.5, 1.5, 0.6, 0.1, 0.0, 0.0])  # interval t → t+1
    velocity = np.zeros((len(speed), 2, 3))
    velocity[:, 0, 0] = speed
    velocity[:, 1, 0] = [0.1] * 3 + [1.0] * 4
    contacts = FootContacts(height=np.column_stack([height, np.full(len(height), 0.01)]), velocity=velocity)
    stance = source_stance(contacts)
    assert stance[:, 0].tolist() == [False, False, True, True, True, True, True, True]
    assert stance[:, 1].tolist() == [True, True, True, False, False, False, False, False]


def test_written_clips_read_back_exactly(robot: RobotModel, tmp_path: Path):
    clip = synthesize_motion(robot, "wave", fps=30.0, seconds=1.0)
    path = write_csv(clip, robot.spec, tmp_path / "wave.csv")
    back, _ = conform(CsvSource().read(path, robot.spec)[0], robot)
    assert back.fps == pytest.approx(30.0, rel=1e-6) and back.num_frames == clip.num_frames
    np.testing.assert_allclose(back.joint_pos, clip.joint_pos, atol=1e-8)
    np.testing.assert_allclose(back.root_quat, clip.root_quat, atol=1e-8)


def test_plausibility_names_what_is_wrong(robot: RobotModel):
    stand = synthesize_motion(robot, "stand", fps=30.0, seconds=0.5)
    assert measure(stand, robot).ok
    sunk = replace(stand, root_pos=stand.root_pos - [0.0, 0.0, 0.05])
    assert any("sinks 0.05" in f for f in measure(sunk, robot).failures)
    names = robot.spec.joint_names
    crossed = stand.joint_pos.copy()
    crossed[:, names.index("left_hip_roll_joint")] = -0.5  # thighs swung into each other
    crossed[:, names.index("right_hip_roll_joint")] = 0.5
    result = measure(replace(stand, joint_pos=crossed), robot, Thresholds(max_median_foot_z_m=1.0))
    assert result.self_penetration_max_m > 0.05 and "hip_yaw_link" in result.worst_geom_pair
    assert len(result.failures) == 1 and "self-penetration" in result.failures[0]
    beyond = stand.joint_pos.copy()
    beyond[:, names.index("left_knee_joint")] = robot.joint_limits[names.index("left_knee_joint"), 1] + 0.1
    assert any("left_knee_joint" in f for f in measure(replace(stand, joint_pos=beyond), robot).failures)


@needs_lafan
def test_sources_carry_their_license(robot: RobotModel):
    """A known source file (matched by SHA-256 against the dataset catalog) records its dataset and license."""
    (source,) = read_sources([LAFAN / "walk1_subject1.csv"], robot, fps=30.0)
    assert source.provenance["dataset"] == "lafan1-g1" and source.provenance["license"] == "CC-BY-NC-ND-4.0"


@pytest.fixture(scope="module")
def k1_retargeted(tmp_path_factory) -> Path:
    """`ufo data retarget` of the two real G1 slices to Booster K1 (run as a user runs it)."""
    if not (LAFAN.is_dir() and K1_MJCF.is_file()):
        pytest.skip("needs ../shared LAFAN1 G1 and the Booster K1 model")
    work = tmp_path_factory.mktemp("retarget")
    (work / "g1").mkdir()
    for name, start, frames in SLICES:
        rows = (LAFAN / f"{name}.csv").read_text().splitlines()[start:start + frames]
        (work / "g1" / f"{name}.csv").write_text("\n".join(rows) + "\n")
    result = _ufo("data", "retarget", "g1", "--from", "g1", "--to", "booster-k1", "--fps", "30", "--out", "k1",
                  "--workers", "1", cwd=work)
    assert result.returncode == 0, result.stderr + result.stdout
    return work


@needs_lafan
@needs_k1
def test_g1_to_k1_passes_validation_with_small_keypoint_errors(k1_retargeted: Path):
    out = k1_retargeted / "k1"
    report = json.loads((out / "retarget_report.json").read_text())
    assert report["format"] == "report" and report["target_robot"] == "booster-k1"
    assert [c["clip"] for c in report["clips"]] == ["run1_subject2", "walk1_subject1"]
    for clip in report["clips"]:
        check = clip["plausibility"]
        assert clip["passed"] and not check["failures"], check["failures"]
        assert check["limit_violation_max_rad"] <= 1e-3 and check["foot_z_min_m"] >= -0.005
        assert abs(check["foot_z_median_m"]) <= 0.03 and check["self_penetration_max_m"] <= 0.02
        errors = clip["keypoint_error_m"]
        assert clip["error_mean_m"] < 0.02 and clip["error_max_m"] < 0.1, errors
        # the root's height is a soft target with planted feet (ROOT_HEIGHT_COST): its error is mostly vertical
        assert errors["left_foot"]["mean"] < 0.005 and errors["root"]["mean"] < 0.03
        assert check["skating_p95_m_s"] <= 0.3 and clip["source_skating_p95_m_s"] > 0
        assert clip["frames"] == 90 and clip["fps"] == pytest.approx(30.0)
    markdown = (out / "retarget_report.md").read_text()
    assert "| walk1_subject1 | 90 |" in markdown and "skating mean / p95 (m/s)" in markdown
    manifest = yaml.safe_load((out / "manifest.yaml").read_text())
    assert manifest["robot"] == "booster-k1"
    assert manifest["datasets"][0]["paths"] == ["clips/run1_subject2.csv", "clips/walk1_subject1.csv"]
    # the output is a normal K1 clip for the motion pipeline: `ufo data check` reads it and agrees
    result = _ufo("data", "check", "k1/clips", "--robot", "booster-k1", cwd=k1_retargeted)
    assert result.returncode == 0 and result.stdout.count(" ok ") == 2, result.stdout + result.stderr


@needs_lafan
@needs_k1
def test_tech_tiny_trains_on_retargeted_k1_clips(k1_retargeted: Path):
    """The README's command, `ufo train --algo tech --robot booster-k1 --preset tiny --data …`, shortened to 512
    environment steps with small networks (as tests/test_eval_suites.py does) to stay within seconds."""
    small = ["env.num_envs=4", "env.threads=2", "train.env_steps=512", "train.seed_steps=256",
             "train.update_every=128", "train.num_updates=1", "train.buffer_size=4096", "train.log_every=256",
             "train.checkpoint_every=512", "train.tensorboard=false", "agent.batch_size=64",
             "agent.critic.hidden=32", "agent.aux_critic.hidden=32", "agent.actor.hidden=32",
             "agent.discriminator.hidden=32", "agent.goal_encoder.hidden=32", "agent.rollout_expert_length=20",
             "agent.te_pretrain_env_steps=256"]
    result = _ufo("train", "--algo", "tech", "--robot", "booster-k1", "--preset", "tiny", "--data",
                  "k1/manifest.yaml", "--out", "run", *[x for s in small for x in ("--set", s)], cwd=k1_retargeted)
    assert result.returncode == 0, result.stderr + result.stdout
    cfg = yaml.safe_load((k1_retargeted / "run" / "config.yaml").read_text())
    assert cfg["robot"] == "booster-k1" and cfg["data"].endswith("k1/manifest.yaml")
    assert (k1_retargeted / "run" / "checkpoints" / "latest").read_text().strip() == "step_000000000512"


def test_unknown_robot_is_named_with_the_known_ones(tmp_path: Path):
    (tmp_path / "clip.csv").write_text("0,0,0.8,0,0,0,1\n")
    result = _ufo("data", "retarget", "clip.csv", "--from", "g1", "--to", "k2", "--out", "out", cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "--to" in result.stderr and "no robot named 'k2'" in result.stderr and "g1" in result.stderr


def test_wrong_joint_count_and_nan_frames_name_file_and_fix(robot: RobotModel, tmp_path: Path):
    clip = synthesize_motion(robot, "stand", fps=30.0, seconds=0.5)
    rows = np.column_stack([clip.root_pos, clip.root_quat[:, [1, 2, 3, 0]], clip.joint_pos])
    # a 22-joint (K1-sized) file given as G1
    np.savetxt(tmp_path / "k1_like.csv", rows[:, :7 + 22], delimiter=",")
    result = _ufo("data", "retarget", "k1_like.csv", "--from", "g1", "--to", "h1", "--fps", "30", "--out", "out",
                  cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "k1_like.csv" in result.stderr and "has 29 columns" in result.stderr and "Wrong robot" in result.stderr
    assert not (tmp_path / "out").exists()  # validated before any work
    rows[3, 7 + 5] = np.nan
    np.savetxt(tmp_path / "nan.csv", rows, delimiter=",")
    result = _ufo("data", "retarget", "nan.csv", "--from", "g1", "--to", "h1", "--fps", "30", "--out", "out",
                  cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "nan.csv, row 4, column 13" in result.stderr and "not finite" in result.stderr
