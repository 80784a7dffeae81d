"""What `ufo eval` leaves in its output folder: `eval.json` (everything), `report.md` (the tables a person
reads), plots (per-clip errors, error over time, goal errors, reward returns, the run's learning curves) and
MP4 videos of chosen tracking episodes, simulation beside reference."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ufo_core.config import atomic_write_text
from ufo_core.eval.compare import paragraph
from ufo_core.eval.suites import POLICIES, Recording
from ufo_core.robot.model import RobotModel
from ufo_core.train.config import too_short_to_judge
from ufo_core.train.run_log import plot_learning_curves

#: what the summary compares, per suite (`ufo_core.eval.compare.PHRASES`)
TRACKING_COMPARED = ["time_to_fall_s", "fall_rate", "upright_share", "mae", "root_height_err"]
GOAL_COMPARED = ["reached", "time_to_fall_s", "final_mae"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt(x: float | int | None, digits: int = 4) -> str:
    if x is None:
        return "–"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def _tracking_rows(result: dict[str, Any]) -> list[str]:
    rows = ["| policy | split | segments | MAE (rad) | MAE over steps | L2 (rad) | EMD | falls | pre-fall MAE |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name in POLICIES:
        if name not in result["policies"]:
            continue
        summary = result["policies"][name]["summary"]
        groups = summary.get("by_split", {result["split"]: summary})
        for split, g in groups.items():
            rows.append(f"| {name} | {split} | {g['clips']} | {_fmt(g['mae']['mean'])} | "
                        f"{_fmt(g['mae_over_steps']['mean'])} | {_fmt(g['mae_l2']['mean'])} | "
                        f"{_fmt(g['emd']['mean'])} | {g['falls']} | {_fmt(g['pre_fall_mae']['mean'])} |")
    return rows


def _quartiles(d: dict[str, Any]) -> str:
    return " / ".join(_fmt(d[k], 2) for k in ("q25", "median", "q75"))


def _share(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _posture_rows(result: dict[str, Any]) -> list[str]:
    rows = ["| policy | split | falls | time to fall, mean (s) | quartiles (s) | upright frames | "
            "reference upright | root height err (m) | root orientation err (rad) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name in POLICIES:
        if name not in result["policies"]:
            continue
        summary = result["policies"][name]["summary"]
        for split, g in summary.get("by_split", {result["split"]: summary}).items():
            rows.append(f"| {name} | {split} | {g['falls']}/{g['clips']} | {_fmt(g['time_to_fall_s']['mean'], 2)} | "
                        f"{_quartiles(g['time_to_fall_s'])} | {_share(g['upright_share']['mean'])} | "
                        f"{_share(g['reference_upright_share']['mean'])} | {_fmt(g['root_height_err']['mean'], 3)} | "
                        f"{_fmt(g['root_rot_err']['mean'], 3)} |")
    return rows


def _goal_rows(result: dict[str, Any]) -> list[str]:
    rows = ["| policy | goals | reached | reached, joints only | final MAE (rad) | time to reach (steps) | falls | "
            "time to fall, mean (s) | quartiles (s) | upright frames | final root height err (m) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, p in result["policies"].items():
        s = p["summary"]
        rows.append(f"| {name} | {s['goals']} | {s['reached']} | {s['reached_joints_only']} | "
                    f"{_fmt(s['final_mae']['mean'])} | {_fmt(s['time_to_reach']['mean'], 1)} | "
                    f"{s['falls']}/{s['goals']} | {_fmt(s['time_to_fall_s']['mean'], 2)} | "
                    f"{_quartiles(s['time_to_fall_s'])} | {_share(s['upright_share']['mean'])} | "
                    f"{_fmt(s['final_root_height_err']['mean'], 3)} |")
    return rows


def _reward_rows(result: dict[str, Any]) -> list[str]:
    names = list(result["policies"])
    rows = ["| reward | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for reward in result["rewards"]:
        rows.append(f"| {reward} | " + " | ".join(_fmt(result["policies"][n]["returns"][reward], 1)
                                                 for n in names) + " |")
    rows.append("| **mean** | " + " | ".join(_fmt(result["policies"][n]["mean_return"], 1) for n in names) + " |")
    posture = {n: result["policies"][n]["posture"] for n in names}
    rows.append("| *falls* | " + " | ".join(f"{p['falls']}/{p['episodes']}" for p in posture.values()) + " |")
    rows.append("| *time to fall, mean (s)* | " + " | ".join(_fmt(p["time_to_fall_s"]["mean"], 2)
                                                          for p in posture.values()) + " |")
    rows.append("| *upright frames* | " + " | ".join(_share(p["upright_share"]["mean"]) for p in posture.values())
                + " |")
    return rows


def _bars(path: Path, labels: list[str], series: dict[str, list[float]], *, ylabel: str, title: str,
          fontsize: int) -> Path:
    """Grouped bars: one group per label, one bar per series."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6, 0.12 * len(labels) * len(series) / 1.5), 3.5))
    width = 0.8 / len(series)
    for i, (name, values) in enumerate(series.items()):
        ax.bar(np.arange(len(labels)) + i * width, values, width, label=name)
    ax.set_xticks(np.arange(len(labels)) + 0.4 - width / 2, labels, rotation=90, fontsize=fontsize)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _curves(path: Path, series: dict[str, list[float]], *, ylabel: str, title: str,
            threshold: float | None = None) -> Path:
    """One line per series against the control step (steps count from 1)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, curve in series.items():
        ax.plot(np.arange(1, len(curve) + 1), curve, label=name)
    if threshold is not None:
        ax.axhline(threshold, color="grey", ls="--", lw=0.8, label="reach threshold")
    ax.set_xlabel("control step")
    ax.set_ylabel(ylabel)
    return _finish(plt, fig, ax, path, title)


def _histogram(path: Path, series: dict[str, list[float]], *, limit: float, title: str) -> Path:
    """Time-to-fall histograms, one outline per policy, over [0, limit] s; the last bin holds the episodes
    that never fell (censored at their length)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.linspace(0, max(limit, 1e-3) * 1.0001, 21)
    for name, values in series.items():
        ax.hist(values, bins=bins, histtype="step", lw=1.5, label=name)
    ax.set_xlabel("time to fall (s); episodes that never fell count their length")
    ax.set_ylabel("episodes")
    return _finish(plt, fig, ax, path, title)


def _finish(plt, fig, ax, path: Path, title: str) -> Path:
    """Title, legend and grid of a one-axis figure; saved and closed."""
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fall_times(result: dict[str, Any], policies: list[str]) -> tuple[dict[str, list[float]], float]:
    series = {n: [e["time_to_fall_s"] for e in result["policies"][n]["episodes"]] for n in policies}
    return series, max((max(v) for v in series.values() if v), default=1.0)


def _plot_tracking(result: dict[str, Any], out: Path) -> list[Path]:
    split, policies = result["split"], [n for n in POLICIES if n in result["policies"]]
    episodes = {n: result["policies"][n]["episodes"] for n in policies}
    labels = [e["clip"] for e in episodes["trained"]]
    per_segment = _bars(out / f"tracking_{split}_per_segment.png", labels,
                        {n: [e["mae"] for e in episodes[n]] for n in policies}, ylabel="joint MAE (rad)",
                        title=f"tracking MAE per segment ({split})", fontsize=5)
    over_time = _curves(out / f"tracking_{split}_error_over_time.png",
                        {n: result["policies"][n]["error_over_time"] for n in policies},
                        ylabel="mean joint error (rad)",
                        title=f"tracking error over time ({split}, mean over segments)")
    series, limit = _fall_times(result, policies)
    falls = _histogram(out / f"tracking_{split}_time_to_fall.png", series, limit=limit,
                       title=f"tracking: time to fall ({split}, {len(labels)} segments)")
    return [per_segment, over_time, falls]


def _plot_goals(result: dict[str, Any], out: Path) -> Path:
    means = {n: np.array([e["errors"] for e in p["episodes"]]).mean(0).tolist() for n, p in result["policies"].items()}
    return _curves(out / "goal_error_over_time.png", means, ylabel="mean joint error to goal (rad)",
                   title=f"goal reaching ({len(result['goals'])} goals, mean)", threshold=result["threshold"])


def _plot_goal_falls(result: dict[str, Any], out: Path) -> Path:
    series, limit = _fall_times(result, list(result["policies"]))
    return _histogram(out / "goal_time_to_fall.png", series, limit=limit,
                      title=f"goal reaching: time to fall ({len(result['goals'])} goals)")


def _plot_rewards(result: dict[str, Any], out: Path) -> list[Path]:
    rewards = result["rewards"]
    returns = _bars(out / "reward_returns.png", rewards,
                    {n: [p["returns"][r] for r in rewards] for n, p in result["policies"].items()},
                    ylabel=f"return over {result['steps']} steps", title="reward optimisation", fontsize=6)
    series, limit = _fall_times(result, list(result["policies"]))
    falls = _histogram(out / "reward_time_to_fall.png", series, limit=limit,
                       title=f"reward tasks: time to fall ({len(rewards)} rewards, from the default pose)")
    return [returns, falls]


def summary_lines(results: dict[str, Any], *, preset: str | None) -> list[str]:
    """The report's plain-words summary: whether the run is long enough to judge, and how the trained policy
    compares with each baseline in each suite."""
    lines = []
    if (note := too_short_to_judge(preset, int(results.get("step", 0)))) is not None:
        lines += [f"**{note}**", ""]
    for result in results.get("tracking", []):
        policies = result["policies"]
        groups = sorted({g for p in policies.values() for g in p["summary"].get("by_split", {})}) or [None]
        for split in groups:
            values = {n: _flat(p["summary"] if split is None or len(groups) == 1 else p["summary"]["by_split"][split])
                      for n, p in policies.items()}
            label = result["split"] if split is None or len(groups) == 1 else split
            lines.append(paragraph(f"**Tracking** ({label}, {values['trained']['clips']:.0f} segments): the trained "
                                   "policy", values, TRACKING_COMPARED))
    if "goal" in results:
        values = {n: _flat(p["summary"]) for n, p in results["goal"]["policies"].items()}
        lines.append(paragraph(f"**Goal reaching** ({len(results['goal']['goals'])} goals; reached = joint error "
                               f"below {results['goal']['threshold']} rad with the goal's posture at the end): the "
                               "trained policy", values, GOAL_COMPARED))
    if "reward" in results and "policies" in results["reward"]:
        values = {n: {"mean_return": p["mean_return"]} for n, p in results["reward"]["policies"].items()}
        lines.append(paragraph(f"**Reward tasks** ({len(results['reward']['rewards'])}): the trained policy",
                               values, ["mean_return"]))
    return [line if not line or line.startswith("**Too short") else f"- {line}" for line in lines
            if line is not None]


def _flat(summary: dict[str, Any]) -> dict[str, float | None]:
    """A summary's numbers as one level: the mean of each statistic, counts and rates as they are."""
    return {k: (v["mean"] if isinstance(v, dict) else v) for k, v in summary.items()
            if isinstance(v, int | float | dict) and (not isinstance(v, dict) or "mean" in v)}


def write_report(out: Path, results: dict[str, Any], *, header: dict[str, str], run_dir: Path | None,
                 preset: str | None = None) -> Path:
    """eval.json, report.md and the plots; returns the report's path. `preset`: the run's, whose budget says
    whether the run is long enough to judge (`ufo_core.train.config.too_short_to_judge`)."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "eval.json", json.dumps(results, indent=1, allow_nan=False) + "\n")
    lines = ["# Evaluation", ""] + [f"- **{k}**: {v}" for k, v in header.items()] + [""]
    if summary := summary_lines(results, preset=preset):
        lines += ["## Summary", "", *summary, ""]
    plots: list[Path] = []
    for result in results.get("tracking", []):
        lines += [f"## Tracking ({result['split']})", "",
                  f"{result['segments']} segments, up to {result['steps']} steps each, every segment in its own "
                  "world. MAE: mean over steps and joints of |q − q_ref| (the paper's metric), averaged over "
                  "segments; MAE over steps pools all steps (the reference tool's global mean); L2: mean over "
                  "steps of ‖q − q_ref‖; EMD: optimal transport between the unordered sets of simulated and "
                  "reference joint vectors (order in time is ignored). Pre-fall: the same before the first fall.",
                  "", *_tracking_rows(result), "",
                  "Posture. A segment has fallen at the first step its root is below "
                  f"{results['settings']['fall']['min_height_fraction']} × the standing height while the "
                  f"reference's is not, or {results['settings']['fall']['max_root_distance']} m from the reference "
                  "root. Time to fall: seconds until then (a segment that never fell counts its whole length, so "
                  "the mean is a lower bound); upright frames: share of steps with the root above that height "
                  "line (reference upright: the same for the clip); root errors: mean |z − z_ref| and the mean "
                  "angle between root orientations.", "", *_posture_rows(result), ""]
        plots += _plot_tracking(result, out)
    if "goal" in results:
        r = results["goal"]
        lines += ["## Goal reaching", "", f"{len(r['goals'])} goals, {r['steps']} steps from each goal clip's "
                  f"first frame. Reached: at the last step, mean joint error below {r['threshold']} rad **with the "
                  "goal's posture** (upright for a standing goal, down for a lying one; a robot lying in the "
                  "default pose reaches no standing goal); time to reach: the step from which that holds to the "
                  "end. Joints only: the reference's test, joint error below the threshold at any step, posture "
                  "ignored. A goal episode has fallen when its root drops below the height line while the goal's "
                  "is above it.", "",
                  *_goal_rows(r), ""]
        plots += [_plot_goals(r, out), _plot_goal_falls(r, out)]
    if "reward" in results:
        r = results["reward"]
        if "skipped" in r:
            lines += ["## Reward optimisation", "", f"Skipped: {r['skipped']}", ""]
        else:
            lines += ["## Reward optimisation", "", f"Latents from {r['samples']:,} motion frames; {r['steps']} "
                      "steps from the default pose; return = sum of the per-step reward (each in [0, 1]). Falls: "
                      "the root below the height line (for the sit and lie rewards that is the task).", "",
                      *_reward_rows(r), ""]
            plots += _plot_rewards(r, out)
    if run_dir is not None and (curves := plot_learning_curves(run_dir / "metrics.csv",
                                                               out / "learning_curves.png")):
        plots.append(curves)
    lines += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots]
    videos = sorted(out.glob("*.mp4"))
    if videos:
        lines += ["", "## Videos (simulation left, reference or goal right)", ""] + [f"- [{v.name}]({v.name})"
                                                                            for v in videos]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report


def render_videos(robot: RobotModel, recording: Recording, out: Path, *, count: int, fps: float,
                  prefix: str) -> list[Path]:
    """MP4s of `count` episodes spread over the recorded ones: simulation, and beside it the reference when
    there is one; one renderer for all of them."""
    from ufo_core.sim.video import VideoRenderer

    worlds = recording.qpos.shape[0]
    picks = sorted({int(i) for i in np.linspace(0, worlds - 1, min(count, worlds)).round()}) if count else []
    if not picks:
        return []
    paths = []
    with VideoRenderer(robot) as renderer:
        for w in picks:
            n = int(recording.lengths[w])
            name = recording.labels[w].replace("/", "_").replace(":", "_").replace("@", "_from_")
            panels = [recording.qpos[w, :n].numpy()]
            if recording.reference is not None:
                panels.append(recording.reference[w, :n].numpy())
            paths.append(renderer.write(panels, out / f"{prefix}_{name}.mp4", fps=fps))
    return paths
