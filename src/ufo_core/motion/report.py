"""A report on a motion library that a person can read: per clip the frames, duration, joint-limit
violations and the lowest point of the feet's collision geometry (≈ 0 when the feet touch the ground),
as Markdown, JSON and a plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ufo_core import formats
from ufo_core.motion.library import MotionLibrary


def clip_rows(library: MotionLibrary) -> list[dict]:
    rows = []
    for c in library.clips:
        low = c.data.bodies.lowest_foot_z
        rows.append({"dataset": c.dataset, "clip": c.clip.name, "split": c.split, "synthetic": c.clip.synthetic,
                     "source_fps": c.data.report.fps, "source_frames": c.data.report.frames,
                     "frames": c.clip.num_frames, "seconds": round(c.clip.duration, 3),
                     "limit_violation_pct": round(c.data.report.limit_violation_pct, 3),
                     "foot_z_median_m": round(float(np.median(low)), 4), "foot_z_min_m": round(float(low.min()), 4),
                     "root_z_median_m": round(float(np.median(c.clip.root_pos[:, 2])), 4)})
    return rows


def write_report(library: MotionLibrary, out: Path, *, title: str) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    rows = clip_rows(library)
    total_s = sum(r["seconds"] for r in rows)
    summary = {**formats.stamp("report"), "title": title, "robot": library.robot.spec.name,
               "control_hz": library.control_hz, "clips": len(rows), "hours": round(total_s / 3600, 4),
               "dataset_weights": library.weights, "rows": rows}
    paths = {"json": out / "motion_report.json", "markdown": out / "motion_report.md",
             "plot": out / "motion_report.png"}
    paths["json"].write_text(json.dumps(summary, indent=2))
    paths["markdown"].write_text(_markdown(summary))
    _plot(library, paths["plot"])
    return paths


def _markdown(summary: dict) -> str:
    lines = [f"# {summary['title']}", "",
             f"Robot `{summary['robot']}`, {summary['clips']} clips, {summary['hours'] * 60:.1f} min at "
             f"{summary['control_hz']:g} Hz. Training mixture: "
             + ", ".join(f"{k} {v:.3f}" for k, v in summary["dataset_weights"].items()) + ".", "",
             "`foot z` is the lowest point of the feet's collision geometry from forward kinematics: about 0 when "
             "a foot touches the ground (foot body origins sit several cm higher).", "",
             "| dataset | clip | split | source fps | frames | seconds | limit viol. % | foot z median (m) "
             "| foot z min (m) | root z median (m) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        lines.append(f"| {r['dataset']} | {r['clip']} | {r['split']} | {r['source_fps']:g} | {r['frames']} | "
                     f"{r['seconds']:.2f} | {r['limit_violation_pct']:.2f} | {r['foot_z_median_m']:.4f} | "
                     f"{r['foot_z_min_m']:.4f} | {r['root_z_median_m']:.3f} |")
    return "\n".join(lines) + "\n"


def _plot(library: MotionLibrary, path: Path, max_clips: int = 12) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = library.clips[:max_clips]
    fig, axes = plt.subplots(len(clips), 1, figsize=(9, 1.7 * len(clips) + 0.6), squeeze=False)
    for ax, c in zip(axes[:, 0], clips, strict=True):
        t = np.arange(c.clip.num_frames) / c.clip.fps
        foot_cm = 100.0 * c.data.bodies.foot_z
        ax.plot(t, foot_cm[:, 0], label="left foot, lowest point (cm)")
        ax.plot(t, foot_cm[:, 1], label="right foot, lowest point (cm)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylim(min(-1.0, float(foot_cm.min()) - 1.0), max(6.0, float(foot_cm.max()) + 1.0))
        ax.set_ylabel("cm")
        root = ax.twinx()
        root.plot(t, c.clip.root_pos[:, 2], color="tab:gray", ls="--", label="root height (m)")
        root.set_ylabel("m")
        title = c.clip.name if c.clip.synthetic else f"{c.dataset}/{c.clip.name}"
        ax.set_title(title, fontsize=9, loc="left")
    handles = axes[0, 0].get_legend_handles_labels()[0] + root.get_legend_handles_labels()[0]
    fig.legend(handles=handles, loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("s")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=90)
    plt.close(fig)
