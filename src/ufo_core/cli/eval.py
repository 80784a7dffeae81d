"""`ufo eval` (the zero-shot suites of a trained run) and `ufo prompt` (one prompt, one video)."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly
from ufo_core.progress import print_row

SUITE_HELP = "tracking | goal | reward | all (reward needs an agent with reward prompting, e.g. fb)."


def _evaluator(run: Path, data: Path | None, settings, *, motion: Path | None = None, fps: float | None = None):
    """The opened run and its Evaluator; `motion`: evaluate on that one file (at `fps` when the file does not
    say) instead of the run's clips."""
    from ufo_core.eval.suites import Evaluator
    from ufo_core.eval.trained import TrainedRun
    from ufo_core.registry import get_registry

    trained = TrainedRun.open(run, data=str(data) if data else None)
    if motion is not None:
        trained.library = trained.motion_file_library(motion, fps=fps)  # in place of the lazily loaded one
    return trained, Evaluator(trained, get_registry().agent(trained.cfg.algo), settings)


def _goals(trained, run: Path, goals_file: Path | None, out: Path, *, own_data: bool):
    """The run's goal poses: a given file, else `<run>/goals.json`, else picked now by the documented rule
    from the training clips and stored there, so that every later evaluation uses the same poses. Goals picked
    from other data (`--data`) go only to the output folder: they are not the run's."""

    from ufo_core.errors import UfoError
    from ufo_core.eval.goals import GoalSelection, load_goals, save_goals, select_goals, stable_frames

    if goals_file is not None:
        return load_goals(goals_file)
    stored = (run if (run / "checkpoints").is_dir() else trained.checkpoint.parent.parent) / "goals.json"
    if not own_data:
        stored = out / "goals.json"
    if stored.is_file():
        return load_goals(stored)
    selection, clips = GoalSelection(), trained.clips("train")
    try:
        goals = select_goals(clips, selection)
    except ValueError as e:  # few clips or few still frames (e.g. synthetic motions): as many goals as there are
        still = sum(stable_frames(c.clip, selection).size for c in clips)
        if still == 0:
            raise UfoError(f"{e} No frame of the run's training clips is still enough for a goal pose: pass "
                           "poses with --goals FILE, or evaluate --suite tracking (or reward)") from None
        asked = selection
        selection = selection.model_copy(update={"count": min(selection.count, still), "max_per_clip": None})
        # expected with few clips (the synthetic default): a note, not a warning with nothing to do
        console.print(f"[dim]goal poses: {selection.count}, with no per-clip cap: the run's {len(clips)} training "
                      f"clips give fewer than {asked.count} at {asked.max_per_clip} a clip[/]")
        goals = select_goals(clips, selection)
    save_goals(stored, goals, selection)
    save_goals(out / "goals.json", goals, selection)
    return goals


@friendly
def evaluate(
    run: Path = typer.Argument(..., help="Run folder (its latest checkpoint) or a checkpoint folder."),
    suite: str = typer.Option("all", "--suite", help=SUITE_HELP),
    data: Path = typer.Option(None, "--data", help="Manifest whose clips to evaluate on (default: the run's)."),
    split: str = typer.Option("all", "--split", help="train | test | all (each split reported separately)."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: <run>/eval/step_<N>)."),
    backend: str = typer.Option("auto", "--backend", help="auto | mujoco | mujoco-warp"),
    segment_s: float = typer.Option(10.0, "--segment-s", help="Tracking segment length; 0: whole clips."),
    max_segments: int = typer.Option(None, "--max-segments", help="Evaluate an evenly spaced subset."),
    goals_file: Path = typer.Option(None, "--goals", help="Goal poses JSON (default: <run>/goals.json, "
                                                          "picked and stored on first use)."),
    videos: int = typer.Option(2, "--videos", help="Tracking episodes to render as MP4 (0: none)."),
    baselines: bool = typer.Option(True, "--baselines/--no-baselines",
                                   help="Also run the untrained and default-pose baselines."),
    domain_rand: bool = typer.Option(False, "--domain-rand", help="Evaluate with the run's domain randomisation."),
    noise: bool = typer.Option(False, "--noise", help="Evaluate with observation noise."),
    torch_threads: int = typer.Option(1, "--torch-threads", min=1,
                                      help="PyTorch CPU threads (the simulator's threads share the cores)."),
) -> None:
    """Zero-shot evaluation of a trained run: tracking (joint MAE, EMD, falls, time to fall, upright share, root
    errors), goal reaching (upright) and reward optimisation, against untrained and default-pose baselines;
    writes eval.json, report.md, plots, videos."""
    if videos:
        from ufo_core.sim.video import choose_gl

        choose_gl()  # before anything imports mujoco
    import torch

    from ufo_core.errors import ConfigError
    from ufo_core.eval.report import write_report
    from ufo_core.eval.suites import SUITES, EvalSettings
    from ufo_core.train.config import too_short_to_judge

    torch.set_num_threads(torch_threads)
    suites = SUITES if suite == "all" else (suite,)
    if any(s not in SUITES for s in suites):
        raise ConfigError(f"--suite '{suite}' is not one of {', '.join(SUITES)}, all", field="--suite")
    settings = EvalSettings.from_data(dict(segment_s=segment_s or None, max_segments=max_segments,
                                           baselines=baselines, domain_rand=domain_rand, noise=noise,
                                           backend=backend), source="ufo eval options")
    trained, evaluator = _evaluator(run, data, settings)
    out = out or trained.checkpoint.parent.parent / "eval" / f"step_{trained.step}"
    created = [p for p in (out, *out.parents) if not p.exists()]  # innermost first
    out.mkdir(parents=True, exist_ok=True)
    try:
        console.print(f"evaluating {trained.cfg.algo} on {trained.cfg.robot} at {trained.step:,} env steps "
                      f"({', '.join(suites)}) → {out}")
        results: dict = {"run": str(run), "checkpoint": str(trained.checkpoint), "step": trained.step,
                         "settings": settings.model_dump(mode="json")}
        fps = trained.cfg.env.control_hz
        if "tracking" in suites:
            with _wall_time("tracking"):
                result, recording = evaluator.tracking(split)
                results["tracking"] = [result]
                for name, p in result["policies"].items():
                    s = p["summary"]
                    print_row(f"tracking {name:>12}: MAE {s['mae']['mean']:.4f} rad, EMD {s['emd']['mean']:.3f}, "
                              f"{s['falls']}/{s['clips']} falls, time to fall {s['time_to_fall_s']['mean']:.2f} s, "
                              f"upright {100 * s['upright_share']['mean']:.0f} % ({p['seconds']:.1f} s)")
                _videos(trained.robot, recording, out, count=videos, fps=fps, prefix="tracking")
        if "goal" in suites:
            with _wall_time("goal"):
                results["goal"], _ = evaluator.goal(_goals(trained, run, goals_file, out, own_data=data is None))
                for name, p in results["goal"]["policies"].items():
                    s = p["summary"]
                    print_row(f"goal     {name:>12}: final MAE {s['final_mae']['mean']:.4f} rad, "
                              f"{s['reached']}/{s['goals']} reached upright ({s['reached_joints_only']} by the "
                              f"joints alone), {s['falls']} falls ({p['seconds']:.1f} s)")
        if "reward" in suites:
            with _wall_time("reward"):
                results["reward"], _ = evaluator.reward()
                for name, p in results["reward"].get("policies", {}).items():
                    print_row(f"reward   {name:>12}: mean return {p['mean_return']:.1f}, "
                              f"{p['posture']['falls']}/{p['posture']['episodes']} falls ({p['seconds']:.1f} s)")
                if "skipped" in results["reward"]:
                    console.print(f"[yellow]reward suite skipped: {results['reward']['skipped']}[/]")
        header = {"run": str(run), "algorithm": trained.cfg.algo, "robot": trained.cfg.robot,
                  "checkpoint": f"{trained.checkpoint.name} ({trained.step:,} env steps)",
                  "device": str(trained.device), "domain randomisation": str(domain_rand),
                  "observation noise": str(noise)}
        report = write_report(out, results, header=header, run_dir=trained.checkpoint.parent.parent,
                              preset=trained.cfg.preset)
        if (note := too_short_to_judge(trained.cfg.preset, trained.step)) is not None:
            console.print(f"[yellow]{note}[/]")
        console.print(f"done: {report}, {out / 'eval.json'}")
    finally:  # a run that fails before writing anything (a damaged checkpoint) leaves no empty result folder
        for folder in created:
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()


@friendly
def prompt(
    run: Path = typer.Argument(..., help="Run folder (its latest checkpoint) or a checkpoint folder."),
    reward: str = typer.Option(None, "--reward", help="A built-in reward name or module:function."),
    goal: str = typer.Option(None, "--goal", help="CLIP:FRAME of the run's motion data (frame at control rate)."),
    motion: Path = typer.Option(None, "--motion", help="A motion file to track (any registered format)."),
    fps: float = typer.Option(None, "--fps", help="Frame rate of the --motion file, for files that do not "
                                                  "say (e.g. a headerless CSV: LAFAN1 is 30)."),
    steps: int = typer.Option(500, "--steps", help="Steps for reward and goal prompts."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: <run>/prompts/<prompt>)."),
    backend: str = typer.Option("auto", "--backend", help="auto | mujoco | mujoco-warp"),
    video: bool = typer.Option(True, "--video/--no-video"),
) -> None:
    """Infer z for one prompt (a reward, a goal pose or a motion), roll the policy out, and write an MP4 and
    the per-step reward or error: what a prompt does, in one command."""
    if video:
        from ufo_core.sim.video import choose_gl

        choose_gl()  # before anything imports mujoco
    import torch

    from ufo_core.errors import ConfigError
    from ufo_core.eval.suites import EvalSettings

    torch.set_num_threads(1)  # one world: one thread, and no contention with the simulator's

    given = [k for k, v in (("--reward", reward), ("--goal", goal), ("--motion", motion)) if v]
    if len(given) != 1:
        raise ConfigError("give exactly one of --reward, --goal, --motion", field="prompt")
    settings = EvalSettings.from_data(dict(baselines=False, backend=backend, segment_s=None, goal_steps=steps,
                                           reward_steps=steps, rewards=[reward] if reward else []),
                                      source="ufo prompt options")
    if motion is not None:
        trained, evaluator = _evaluator(run, None, settings, motion=motion, fps=fps)
        result, recording = evaluator.tracking("all")
        column, name = "joint_error_rad", motion.stem
    else:
        trained, evaluator = _evaluator(run, None, settings)
        if reward:
            result, recording = evaluator.reward()
            if recording is None:
                raise ConfigError(result["skipped"], field="--reward")
            column, name = "reward", recording.labels[0].replace(":", "_").replace(".", "_")
        else:
            result, recording = evaluator.goal([_goal_pose(trained, goal)])
            column, name = "joint_error_rad", goal.replace(":", "_")
    out = out or trained.checkpoint.parent.parent / "prompts" / name
    out.mkdir(parents=True, exist_ok=True)
    with (out / "per_step.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", column])
        n = int(recording.lengths[0]) - 1
        writer.writerows((t + 1, f"{float(v):.6g}") for t, v in enumerate(recording.per_step[0, :n]))
    (out / "result.json").write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    valid = recording.per_step[0, :n]  # the first episode's own steps, none of its padding
    summary = (f"return {float(valid.sum()):.1f} over {n} steps" if column == "reward"
               else f"mean joint error {float(valid.mean()):.4f} rad")
    if video:
        _videos(trained.robot, recording, out, count=1, fps=trained.cfg.env.control_hz, prefix="prompt")
    console.print(f"{given[0]} {reward or goal or motion}: {summary} → {out}")


@contextmanager
def _wall_time(suite: str) -> Iterator[None]:
    """Print a suite's wall time (rollouts of every policy, metrics, videos) when it completes: what a GPU
    lease must budget for (the per-policy figures count the rollouts only)."""
    started = time.monotonic()
    yield
    console.print(f"[dim]{suite} suite: {time.monotonic() - started:.1f} s wall[/]")


def _videos(robot, recording, out: Path, **kwargs) -> None:
    """Render, or say why not: a machine without an MP4 encoder or an OpenGL platform still gets every number
    and plot."""
    from rich.markup import escape

    from ufo_core.eval.report import render_videos
    from ufo_core.sim.video import VideoError

    try:
        render_videos(robot, recording, out, **kwargs)
    except VideoError as e:
        console.print(f"[yellow]videos skipped: {escape(str(e))}; or pass --videos 0[/]")
    except Exception as e:  # a render that fails after it started: the evaluation's numbers still count
        console.print(f"[red]videos failed ({type(e).__name__}: {escape(str(e))}); the numbers and plots are "
                      "unaffected; pass --videos 0 to skip them[/]")


def _goal_pose(trained, spec: str):
    from ufo_core.eval.goals import goal_at
    from ufo_core.eval.trained import EvalError

    name, _, frame = spec.rpartition(":")
    if not name or not frame.isdigit():
        raise EvalError(f"--goal '{spec}': expected CLIP:FRAME, e.g. walk1_subject1:120")
    matches = [c for c in trained.library.clips if c.clip.name == name]
    if not matches:
        names = ", ".join(sorted(c.clip.name for c in trained.library.clips)[:12])
        raise EvalError(f"--goal: no clip '{name}' in the run's motion data (some there: {names})")
    clip, index = matches[0], int(frame)
    if index >= clip.clip.num_frames:
        raise EvalError(f"--goal: clip '{name}' has {clip.clip.num_frames} frames at the control rate; frame "
                        f"{index} is past its end")
    return goal_at(clip, index)
