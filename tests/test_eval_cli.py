"""`ufo eval` and `ufo prompt` as a user runs them, on a real tiny FB run made by `ufo train`: the files they
write (eval.json that strict JSON parsers accept, report.md whose tables match it and whose plot links exist,
videos beside the reference), goal poses stored with the run and reused, train and test splits of a manifest
reported apart, the per-step CSV of every kind of prompt (built-in and user rewards, a goal frame, a motion
file), and one-line errors with exit code 2 for bad input.

Most commands run in-process (typer's CliRunner, one PyTorch thread); those that render video or need
PYTHONPATH run as real subprocesses, since MuJoCo's GL platform is chosen before mujoco is first imported.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner, Result

from tests.shared_data import shared_reason
from ufo_core.cli.main import app
from ufo_core.eval.goals import load_goals, save_goals
from ufo_core.robot import simplify
from ufo_core.sim.video import offscreen_platform

MOTIONS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
LAFAN = MOTIONS / "lafan1_g1"
needs_lafan = pytest.mark.skipif(not (LAFAN / "walk1_subject1.csv").is_file() or
                                 not (LAFAN / "dance1_subject1.csv").is_file(),
                                 reason=shared_reason("real LAFAN1 G1 clips", "data/motions/lafan1_g1"))
needs_gl = pytest.mark.skipif(offscreen_platform() is None and "MUJOCO_GL" not in os.environ,
                              reason="no offscreen OpenGL (apt-get install libosmesa6 or libegl1) and no MUJOCO_GL")

#: `ufo train` of a tiny FB run: 4 worlds, 512 env steps, one update per 128 steps, small networks.
TRAIN = ["train", "--algo", "fb", "--robot", "g1", "--preset", "tiny", "--num-envs", "4", "--env-steps", "512",
         "--seed", "3", "--backend", "mujoco",
         *[a for kv in ("env.threads=2", "train.seed_steps=256", "train.update_every=128", "train.num_updates=1",
                        "train.buffer_size=4096", "train.log_every=256", "train.checkpoint_every=512",
                        "train.tensorboard=false", "agent.batch_size=64", "agent.forward.hidden=32",
                        "agent.backward.hidden=32", "agent.critic.hidden=32", "agent.aux_critic.hidden=32",
                        "agent.actor.hidden=32", "agent.discriminator.hidden=32", "agent.rollout_expert_length=20",
                        "agent.update_z_every_step=10") for a in ("--set", kv)]]
QUICK = ["--backend", "mujoco"]


def strict_json(path: Path):
    """json.loads that refuses NaN and ±Infinity, as strict parsers (and `allow_nan=False`) do."""
    def refuse(token: str):
        raise ValueError(f"{path} contains {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def ufo(*args: str) -> Result:
    return CliRunner().invoke(app, list(args))


def ufo_process(*args: str, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    full = {**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1", **env}
    return subprocess.run([sys.executable, "-m", "ufo_core", *args], cwd=cwd, env=full, capture_output=True,
                          text=True, timeout=300)


def error_line(result: Result) -> str:
    """The single `error:` line of a failed command (exit code 2, no traceback)."""
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit) and "Traceback" not in result.output, result.output
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open() as f:
        header, *rows = list(csv.reader(f))
    return header, rows


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module", autouse=True)
def cli_env(tmp_path_factory) -> Iterator[None]:
    """One PyTorch thread (its pool and the simulator's threads fight over 2 cores, many times slower), the
    collider fit computed once for the in-process commands (a pure function of the MJCF that takes 1.7 s per
    environment), a motion cache of this module's own, wide console lines; all restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simplify, "simplify_collisions", functools.lru_cache(simplify.simplify_collisions))
        mp.setenv("UFO_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        mp.setenv("COLUMNS", "200")
        yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A tiny FB run on the synthetic default motions, made by `ufo train`."""
    path = tmp_path_factory.mktemp("fb") / "run"
    result = ufo(*TRAIN, "--out", str(path))
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def evaluated(run: Path) -> tuple[Path, Result]:
    """`ufo eval RUN --max-segments 3 --videos 0`: every suite, with the default output folder."""
    result = ufo("eval", str(run), "--max-segments", "3", "--videos", "0", *QUICK)
    assert result.exit_code == 0, result.output
    return run / "eval" / "step_512", result


# ---------------------------------------------------------------------------------------------- ufo eval


def test_eval_writes_strict_json_with_every_suite_and_split_summaries(evaluated):
    """eval.json: every suite with the three policies, tracking summarised by split, numbers a strict parser
    accepts, the settings used (no randomisation, no noise)."""
    out, result = evaluated
    data = strict_json(out / "eval.json")
    assert data["step"] == 512 and data["checkpoint"].endswith("step_000000000512")
    walls = dict(re.findall(r"(tracking|goal|reward) suite: ([0-9.]+) s wall", result.output))
    assert set(walls) == {"tracking", "goal", "reward"} and all(float(v) > 0 for v in walls.values())
    assert data["settings"]["domain_rand"] is False and data["settings"]["noise"] is False
    assert data["settings"]["max_segments"] == 3
    policies = {"trained", "untrained", "default_pose"}
    [tracking] = data["tracking"]
    assert tracking["split"] == "all" and tracking["segments"] == 3 and set(tracking["policies"]) == policies
    for p in tracking["policies"].values():
        assert len(p["episodes"]) == 3 and len(p["error_over_time"]) == tracking["steps"]
        assert set(p["summary"]["by_split"]) == {"train"} and p["summary"]["by_split"]["train"]["clips"] == 3
    goal = data["goal"]
    assert set(goal["policies"]) == policies and goal["steps"] == 500
    assert all(len(e["errors"]) == 500 for e in goal["policies"]["trained"]["episodes"])
    reward = data["reward"]
    assert set(reward["policies"]) == policies and len(reward["rewards"]) == 35 and "stand-still" in reward["rewards"]
    for p in reward["policies"].values():
        assert set(p["returns"]) == set(reward["rewards"])
        assert all(0 <= v <= reward["steps"] for v in p["returns"].values())  # each reward in [0, 1]


def test_report_tables_match_the_json_and_link_plots_that_exist(evaluated):
    """report.md has a tracking, goal and reward section whose rows carry eval.json's numbers, and every
    plot it links is a real PNG in the output folder (learning curves from the run's metrics included)."""
    out, result = evaluated
    data = strict_json(out / "eval.json")
    report = (out / "report.md").read_text()
    for heading in ("## Tracking (all)", "## Goal reaching", "## Reward optimisation", "## Plots"):
        assert heading in report
    for name, p in data["tracking"][0]["policies"].items():
        s = p["summary"]["by_split"]["train"]
        assert f"| {name} | train | 3 | {s['mae']['mean']:.4f} | " in report
    for name, p in data["goal"]["policies"].items():
        assert f"| {name} | {p['summary']['goals']} | {p['summary']['reached']} | " in report
    trained = data["reward"]["policies"]["trained"]["returns"]["stand-still"]
    assert re.search(rf"^\| stand-still \| {trained:.1f} \| ", report, re.M)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert set(links) == {"tracking_all_per_segment.png", "tracking_all_error_over_time.png",
                          "tracking_all_time_to_fall.png", "goal_error_over_time.png", "goal_time_to_fall.png",
                          "reward_returns.png", "reward_time_to_fall.png", "learning_curves.png"}
    for link in links:
        assert (out / link).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / link).stat().st_size > 5_000
    assert "EMD: optimal transport between the unordered sets" in report and "order in time is ignored" in report
    assert "Videos" not in report and not list(out.glob("*.mp4"))
    assert "tracking      trained: MAE" in result.stdout
    # posture beside the joint errors, and a summary in words against each baseline
    for name, p in data["tracking"][0]["policies"].items():
        s = p["summary"]["by_split"]["train"]
        assert f"| {name} | train | {s['falls']}/3 | {s['time_to_fall_s']['mean']:.2f} | " in report
    for p in data["goal"]["policies"].values():
        s = p["summary"]
        assert s["reached"] <= s["reached_joints_only"] and 0 <= s["upright_share"]["mean"] <= 1
    summary = report.split("## Summary", 1)[1].split("\n## ", 1)[0]
    assert "**Too short to judge: 512 env steps are" in summary and "192,000,000" in summary
    assert re.search(r"^- \*\*Tracking\*\* \(all, 3 segments\): the trained policy falls (later than|earlier than|"
                     r"at about the same time as) the untrained policy \(\d+\.\d\d s vs \d+\.\d\d s\) (and|but) "
                     r"\w+ .* the default pose \(.*\. It falls in .*\. It is upright in ", summary, re.M)
    assert "- **Goal reaching** (" in summary and "goals upright" in summary and "- **Reward tasks** (35)" in summary
    assert "Too short to judge" in result.stdout


def test_goals_are_stored_with_the_run_and_reused(run: Path, evaluated, tmp_path):
    """The first evaluation stores its goal poses as RUN/goals.json (and a copy in its output); a later one
    reads that file rather than picking again: edited to two goals, the next evaluation uses exactly those,
    and leaves the file as it was; --goals FILE overrides it."""
    out, _ = evaluated
    stored = load_goals(run / "goals.json")
    assert load_goals(out / "goals.json") == stored
    labels = [f"{g.clip}@{g.frame}" for g in stored]
    assert strict_json(out / "eval.json")["goal"]["goals"] == labels

    save_goals(run / "goals.json", stored[-2:])
    before = (run / "goals.json").read_text()
    again = ufo("eval", str(run), "--suite", "goal", "--videos", "0", "--no-baselines", "--out",
                str(tmp_path / "again"), *QUICK)
    assert again.exit_code == 0, again.output
    data = strict_json(tmp_path / "again" / "eval.json")
    assert data["goal"]["goals"] == labels[-2:] and set(data) == {"run", "checkpoint", "step", "settings", "goal"}
    assert (run / "goals.json").read_text() == before

    save_goals(tmp_path / "mine.json", stored[:1])
    mine = ufo("eval", str(run), "--suite", "goal", "--videos", "0", "--goals", str(tmp_path / "mine.json"),
               "--no-baselines",
               "--out", str(tmp_path / "mine"), *QUICK)
    assert mine.exit_code == 0, mine.output
    data = strict_json(tmp_path / "mine" / "eval.json")
    assert data["goal"]["goals"] == labels[:1] and set(data["goal"]["policies"]) == {"trained"}
    assert (run / "goals.json").read_text() == before


@needs_lafan
def test_eval_on_a_manifest_reports_train_and_test_apart(run: Path, tmp_path):
    """--data with a manifest whose second dataset is `split: test` (real LAFAN1 G1 files): the tracking
    summary and report have a train and a test row per policy; --split test evaluates only the test clips."""
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump({"robot": "g1", "datasets": [
        {"name": "lafan", "paths": [str(LAFAN / "walk1_subject1.csv")], "fps": 30},
        {"name": "heldout", "paths": [str(LAFAN / "dance1_subject1.csv")], "fps": 30, "split": "test"}]}))
    result = ufo("eval", str(run), "--data", str(manifest), "--suite", "tracking", "--segment-s", "1",
                 "--max-segments", "4", "--videos", "0", "--out", str(tmp_path / "both"), *QUICK)
    assert result.exit_code == 0, result.output
    [tracking] = strict_json(tmp_path / "both" / "eval.json")["tracking"]
    episodes = tracking["policies"]["trained"]["episodes"]
    assert {e["clip"].split("@")[0]: e["split"] for e in episodes} == {"walk1_subject1": "train",
                                                                       "dance1_subject1": "test"}
    by_split = tracking["policies"]["trained"]["summary"]["by_split"]
    assert {k: v["clips"] for k, v in by_split.items()} == {"train": 2, "test": 2}
    test_mae = np.mean([e["mae"] for e in episodes if e["split"] == "test"])
    assert by_split["test"]["mae"]["mean"] == pytest.approx(test_mae)
    report = (tmp_path / "both" / "report.md").read_text()
    for policy in ("trained", "untrained", "default_pose"):
        assert f"| {policy} | train | 2 |" in report and f"| {policy} | test | 2 |" in report

    result = ufo("eval", str(run), "--data", str(manifest), "--suite", "tracking", "--split", "test",
                 "--segment-s", "1", "--max-segments", "2", "--videos", "0", "--no-baselines",
                 "--out", str(tmp_path / "test"), *QUICK)
    assert result.exit_code == 0, result.output
    [tracking] = strict_json(tmp_path / "test" / "eval.json")["tracking"]
    assert tracking["split"] == "test"
    assert {e["split"] for e in tracking["policies"]["trained"]["episodes"]} == {"test"}
    assert "## Tracking (test)" in (tmp_path / "test" / "report.md").read_text()


@needs_gl
def test_eval_video_shows_the_simulation_beside_its_reference(run: Path, tmp_path):
    """--videos 1 (a real process, offscreen OpenGL): one MP4 of a whole (0.1 s) segment, simulation and
    reference side by side, identical at the first frame (the world starts at the reference), listed in the
    report; --domain-rand and --noise are recorded in eval.json and the report's header."""
    import imageio.v2 as imageio

    out = tmp_path / "video"
    result = ufo_process("eval", str(run), "--suite", "tracking", "--segment-s", "0.1", "--max-segments", "1",
                         "--videos", "1", "--domain-rand", "--noise", "--out", str(out), *QUICK, cwd=tmp_path)
    assert result.returncode == 0, result.stderr + result.stdout
    [video] = list(out.glob("*.mp4"))
    assert video.name == "tracking_synthetic_stand_from_0.mp4"
    reader = imageio.get_reader(video)
    frames = [reader.get_data(i) for i in range(reader.count_frames())]
    assert len(frames) == 5 and frames[0].shape == (360, 960, 3)  # 5 frames at 50 Hz; two 480-wide panels
    first = frames[0].astype(float)
    assert first.std() > 5 and np.abs(first[:, :480] - first[:, 480:]).mean() < 2.0
    report = (out / "report.md").read_text()
    assert f"[{video.name}]({video.name})" in report
    assert "**domain randomisation**: True" in report and "**observation noise**: True" in report
    settings = strict_json(out / "eval.json")["settings"]
    assert settings["domain_rand"] is True and settings["noise"] is True


# ---------------------------------------------------------------------------------------------- ufo prompt


def test_prompt_builtin_reward(run: Path):
    """--reward stand-still: result.json with that reward alone (no baselines) and per_step.csv with one row
    per step whose sum is the return."""
    result = ufo("prompt", str(run), "--reward", "stand-still", "--steps", "20", "--no-video", *QUICK)
    assert result.exit_code == 0, result.output
    out = run / "prompts" / "stand-still"
    header, rows = csv_rows(out / "per_step.csv")
    assert header == ["step", "reward"] and [int(r[0]) for r in rows] == list(range(1, 21))
    values = [float(r[1]) for r in rows]
    assert all(0 <= v <= 1 for v in values)
    data = strict_json(out / "result.json")
    assert data["rewards"] == ["stand-still"] and data["steps"] == 20 and set(data["policies"]) == {"trained"}
    assert data["policies"]["trained"]["returns"]["stand-still"] == pytest.approx(sum(values), abs=1e-4)
    assert f"return {sum(values):.1f} over 20 steps" in result.stdout


def test_prompt_user_reward_from_pythonpath(run: Path, tmp_path):
    """--reward my_rewards:height from a module on PYTHONPATH (a real process): the per-step values are the
    root height after each step, starting from the standing default pose (G1: 0.785 m); with video, the
    prompt's MP4 is written next to them."""
    (tmp_path / "my_rewards.py").write_text("def height(state):\n    return state.root_pos[:, 2]\n")
    args = ["prompt", str(run), "--reward", "my_rewards:height", "--steps", "8", "--out", str(tmp_path / "p"),
            *QUICK]
    gl = offscreen_platform() is not None or "MUJOCO_GL" in os.environ
    result = ufo_process(*args, *([] if gl else ["--no-video"]), cwd=tmp_path, PYTHONPATH=str(tmp_path))
    assert result.returncode == 0, result.stderr + result.stdout
    header, rows = csv_rows(tmp_path / "p" / "per_step.csv")
    heights = [float(r[1]) for r in rows]
    assert header == ["step", "reward"] and len(rows) == 8
    assert heights[0] == pytest.approx(0.785, abs=0.01) and all(0 < h < 0.9 for h in heights)
    assert strict_json(tmp_path / "p" / "result.json")["rewards"] == ["my_rewards:height"]
    if gl:
        import imageio.v2 as imageio

        [video] = list((tmp_path / "p").glob("*.mp4"))
        assert video.name == "prompt_my_rewards_height.mp4"
        assert imageio.get_reader(video).count_frames() == 9


def test_prompt_goal_frame(run: Path, tmp_path):
    """--goal CLIP:FRAME (the clip's last frame): per_step.csv has the joint error to that pose at each step,
    and result.json the one goal it was asked for."""
    result = ufo("prompt", str(run), "--goal", "synthetic/squat:200", "--steps", "20", "--no-video",
                 "--out", str(tmp_path / "g"), *QUICK)
    assert result.exit_code == 0, result.output
    header, rows = csv_rows(tmp_path / "g" / "per_step.csv")
    assert header == ["step", "joint_error_rad"] and [int(r[0]) for r in rows] == list(range(1, 21))
    data = strict_json(tmp_path / "g" / "result.json")
    assert data["goals"] == ["synthetic/squat@200"] and set(data["policies"]) == {"trained"}
    errors = data["policies"]["trained"]["episodes"][0]["errors"]
    assert [float(r[1]) for r in rows] == pytest.approx(errors, rel=1e-5)


def test_prompt_motion_file(run: Path, tmp_path):
    """--motion FILE: a 46-row 30 fps CSV (a slice of a real LAFAN1 G1 clip, or a synthetic clip written in the
    same layout) is 76 frames at 50 Hz, so 75 tracked steps in per_step.csv; a headerless CSV needs --fps,
    and without it the error says so."""
    from ufo_robots.g1 import g1_spec

    from ufo_core.motion.synth import synthesize_motion
    from ufo_core.robot.model import RobotModel

    motion = tmp_path / "slice.csv"
    if (LAFAN / "walk1_subject1.csv").is_file():
        motion.write_text("".join((LAFAN / "walk1_subject1.csv").read_text().splitlines(keepends=True)[300:346]))
    else:
        clip = synthesize_motion(RobotModel.load(g1_spec()), "wave", fps=30.0, seconds=1.5)
        table = np.concatenate([clip.root_pos, clip.root_quat[:, [1, 2, 3, 0]], clip.joint_pos], axis=1)
        np.savetxt(motion, table, delimiter=",", fmt="%.9g")
    assert error_line(ufo("prompt", str(run), "--motion", str(motion), "--no-video", *QUICK)).count("--fps")

    result = ufo("prompt", str(run), "--motion", str(motion), "--fps", "30", "--no-video",
                 "--out", str(tmp_path / "m"), *QUICK)
    assert result.exit_code == 0, result.output
    header, rows = csv_rows(tmp_path / "m" / "per_step.csv")
    assert header == ["step", "joint_error_rad"] and len(rows) == 75
    [episode] = strict_json(tmp_path / "m" / "result.json")["policies"]["trained"]["episodes"]
    assert episode["clip"] == "slice@0" and episode["steps"] == 75 and episode["split"] == "test"
    assert episode["mae"] == pytest.approx(np.mean([float(r[1]) for r in rows]), rel=1e-4)
    assert f"mean joint error {episode['mae']:.4f} rad" in result.stdout


# ---------------------------------------------------------------------------------------------- bad input


def test_bad_input_is_one_line_and_exit_code_2(run: Path, tmp_path):
    """Each mistake is one `error:` line saying what is wrong, exit code 2, no traceback."""
    (tmp_path / "bad_rewards.py").write_text("def flat(state):\n    return state.root_pos\n")
    sys.path.insert(0, str(tmp_path))
    try:
        bad_shape = error_line(ufo("prompt", str(run), "--reward", "bad_rewards:flat", "--steps", "5",
                                   "--no-video", *QUICK))
    finally:
        sys.path.remove(str(tmp_path))
    assert "bad_rewards:flat" in bad_shape and "shape" in bad_shape
    prompt = ["prompt", str(run), "--steps", "5", "--no-video", *QUICK]
    cases = {
        "--suite 'dance' is not one of tracking, goal, reward, all": ["eval", str(run), "--suite", "dance",
                                                                     "--videos", "0"],
        "expected CLIP:FRAME": [*prompt, "--goal", "synthetic/stand"],
        "no clip 'walk9'": [*prompt, "--goal", "walk9:3"],
        "has 201 frames at the control rate; frame 201 is past its end": [*prompt, "--goal", "synthetic/stand:201"],
        "unknown reward 'stand_still'. Did you mean 'stand-still'": [*prompt, "--reward", "stand_still"],
        "give exactly one of --reward, --goal, --motion": [*prompt, "--reward", "stand-still", "--goal",
                                                           "synthetic/stand:3"],
        "no such file": [*prompt, "--motion", str(tmp_path / "missing.csv")],
        "no clips in split 'test'": ["eval", str(run), "--split", "test", "--suite", "tracking", "--videos", "0",
                                     *QUICK],
        "segments of 0.01 s are 0 frames at 50 Hz": ["eval", str(run), "--suite", "tracking", "--segment-s", "0.01",
                                                     "--videos", "0", *QUICK],
        "field 'max_segments'": ["eval", str(run), "--max-segments", "0", "--videos", "0"],
        "field 'goal_steps'": [*prompt, "--goal", "synthetic/stand:3", "--steps", "0"],
    }
    for expected, args in cases.items():
        assert expected in error_line(ufo(*args)), args
    assert "give exactly one of" in error_line(ufo(*prompt))
    empty = tmp_path / "not_a_run"
    empty.mkdir()
    for args in (["eval", str(empty), "--videos", "0"], ["prompt", str(empty), "--reward", "stand-still",
                                                         "--no-video"]):
        assert "no checkpoint here" in error_line(ufo(*args))
