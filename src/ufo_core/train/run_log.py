"""Metric rows of a run: `metrics.csv` (the record), TensorBoard events and optionally W&B (for browsing),
and `learning_curves.png` (for a person who wants one picture).

The CSV's columns are fixed by its first row; a later row with new keys rewrites the file with the wider
header (rare: e.g. the first row after the seed phase adds the agent's losses). On resume the rows after the
checkpoint's step are dropped, so the file always describes one uninterrupted run.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from pathlib import Path

from ufo_core.atomic import atomic_output

STEP = "env_steps"


class RunLog:
    def __init__(self, run_dir: Path, *, tensorboard: bool, wandb_project: str | None, resume_step: int | None,
                 config: dict):
        self.path = run_dir / "metrics.csv"
        self.rows: list[dict[str, float]] = []
        if resume_step is not None and self.path.exists():
            self.rows = [r for r in read_metrics(self.path) if r[STEP] <= resume_step]
            self._rewrite()
        elif self.path.exists():
            self.path.unlink()
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # the optional `tensorboard` package is absent (e.g. a bare GPU image)
                warnings.warn("tensorboard is not installed: metrics go to metrics.csv only", stacklevel=2)
            else:
                self.tb = SummaryWriter(str(run_dir / "tensorboard"),
                                        purge_step=None if resume_step is None else resume_step + 1)
        self.wandb = None
        if wandb_project:
            try:
                import wandb
            except ImportError:
                raise ImportError("train.wandb is on but wandb is not installed: `pip install wandb`") from None
            self.wandb = wandb.init(project=wandb_project, dir=str(run_dir), config=config, resume="allow",
                                    name=run_dir.name)

    def write(self, row: dict[str, float]) -> None:
        new_keys = self.rows and set(row) - set(self.rows[0])
        self.rows.append(row)
        if new_keys or not self.path.exists():
            self._rewrite()
        else:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, fieldnames=self._header()).writerow(row)
        step = int(row[STEP])
        if self.tb is not None:
            for k, v in row.items():
                if k != STEP:
                    self.tb.add_scalar(k, v, step)
            self.tb.flush()
        if self.wandb is not None:
            self.wandb.log(row, step=step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
        if self.wandb is not None:
            self.wandb.finish()

    def _header(self) -> list[str]:
        keys: dict[str, None] = {}
        for r in self.rows:
            keys.update(dict.fromkeys(r))
        return list(keys)

    def _rewrite(self) -> None:
        with atomic_output(self.path) as tmp, tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._header())
            writer.writeheader()
            writer.writerows(self.rows)


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]


#: the default-pose baseline's metrics in the step-0 row (`ufo_core.train.tracking_eval`): drawn as lines in the
#: matching eval/ panels, not as panels of their own
BASELINE = "baseline/default_pose/"
#: the training-time evaluation's metrics, in the order the plot and the run report show them
EVAL_ORDER = ("eval/fall_rate", "eval/time_to_fall_s", "eval/time_to_fall_median_s", "eval/upright_share",
              "eval/root_height_err", "eval/root_rot_err", "eval/mae", "eval/pre_fall_mae", "eval/emd")


def plot_learning_curves(metrics_csv: Path, out: Path, *,
                         exclude: tuple[str, ...] = ("time/", BASELINE, "eval/segments")) -> Path | None:
    """One panel per logged metric against env steps, the training-time evaluation's first (fall rate, time to
    fall, upright share, ...; the default pose as a dashed line); None when there is nothing to plot yet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_csv) if metrics_csv.exists() else []
    keys = [k for k in dict.fromkeys(k for r in rows for k in r) if k != STEP and not k.startswith(exclude)]
    if not rows or not keys:
        return None
    keys = ([k for k in EVAL_ORDER if k in keys] + [k for k in keys if k.startswith("eval/") and k not in EVAL_ORDER]
            + [k for k in keys if not k.startswith("eval/")])
    baseline = {k[len(BASELINE):]: v for r in rows for k, v in r.items() if k.startswith(BASELINE)}
    last_step = max(r[STEP] for r in rows)
    cols = min(4, len(keys))
    nrows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 2.8 * nrows), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        pts = [(r[STEP], r[key]) for r in rows if key in r]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="." if len(pts) < 30 else None,
                label="policy" if key.startswith("eval/") else None)
        if key.startswith("eval/") and (line := baseline.get(key[len("eval/"):])) is not None:
            ax.axhline(line, color="grey", ls="--", lw=1, label="default pose")
            ax.legend(fontsize=6)
        if last_step > 0:  # one x range for every panel: a metric logged once still sits where it was logged
            ax.set_xlim(-0.02 * last_step, 1.02 * last_step)
        ax.set_title(key, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    fig.supxlabel("environment steps")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


EVAL_LABELS = {"eval/fall_rate": "fall rate", "eval/time_to_fall_s": "time to fall, mean (s)",
               "eval/time_to_fall_median_s": "time to fall, median (s)", "eval/upright_share": "upright frames",
               "eval/root_height_err": "root height error (m)", "eval/root_rot_err": "root orientation error (rad)",
               "eval/mae": "joint MAE (rad)", "eval/pre_fall_mae": "joint MAE before the fall (rad)",
               "eval/emd": "EMD"}


def evaluation_lines(rows: list[dict[str, float]]) -> list[str]:
    """The run report's evaluation section: the latest training-time evaluation beside the untrained policy
    (the step-0 evaluation) and the default pose, as a table and in words."""
    from ufo_core.eval.compare import paragraph

    evals = [r for r in rows if "eval/mae" in r]
    if not evals:
        return []
    first, last = evals[0], evals[-1]
    start = int(first[STEP]) == 0
    baseline = {f"eval/{k[len(BASELINE):]}": v for k, v in first.items() if k.startswith(BASELINE)}
    columns = {"default pose": baseline} if baseline else {}
    if start:
        columns["untrained (step 0)"] = first
    if last is not first or not start:
        columns[f"policy at {int(last[STEP]):,} env steps"] = last
    lines = ["## Training-time evaluation", "",
             f"Tracking of the training clips ({int(last.get('eval/segments', 0))} segments, no randomisation): "
             "falls are the root below half the standing height while the reference's is not, or 0.5 m from the "
             "reference root; time to fall counts a segment that never fell at its whole length.", "",
             "| metric | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for key in EVAL_ORDER:
        if any(key in c for c in columns.values()):
            cells = [_cell(key, c.get(key)) for c in columns.values()]
            lines.append(f"| {EVAL_LABELS[key]} | " + " | ".join(cells) + " |")
    lines.append("")
    if last is first and start:
        lines.append("Only the evaluation before the first step has run (the run ended before `train.eval_every` "
                     "transitions): the table shows the untrained policy.")
    elif last is not first:
        def strip(r: dict[str, float]) -> dict[str, float]:
            return {k[len("eval/"):]: v for k, v in r.items() if k.startswith("eval/")}

        values = {"trained": strip(last)} | ({"untrained": strip(first)} if start else {}) | \
                 ({"default_pose": strip(baseline)} if baseline else {})
        text = paragraph(f"At {int(last[STEP]):,} env steps the policy", values,
                         ["time_to_fall_s", "fall_rate", "upright_share", "root_height_err", "mae"])
        lines += [text] if text else []
    return [*lines, ""]


def _cell(key: str, value: float | None) -> str:
    if value is None:
        return "–"
    if key in ("eval/fall_rate", "eval/upright_share"):
        return f"{100 * value:.0f} %"
    return f"{value:.3f}"


def write_run_report(run_dir: Path, *, title: str, facts: dict[str, str], rows: list[dict[str, float]],
                     preset: str | None = None, notes: Sequence[str] = ()) -> Path:
    """`report.md`: what ran, on what, and where it got to: whether it is long enough to judge (against the
    preset's budget, `ufo_core.train.config.too_short_to_judge`), `notes` (e.g. a schedule that makes no
    update), the training-time evaluation against its baselines, the last row and the learning-curve plot."""
    from ufo_core.train.config import too_short_to_judge

    lines = [f"# {title}", "", *(f"- **{k}**: {v}" for k, v in facts.items()), ""]
    verdict = too_short_to_judge(preset, int(rows[-1][STEP]) if rows else 0)
    if verdict or notes:
        lines += ["## Summary", "", *([f"**{verdict}**"] if verdict else []), *(f"- {n}" for n in notes), ""]
    lines += evaluation_lines(rows)
    if rows:
        last = rows[-1]
        lines += ["## Last row of metrics.csv", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {v:.6g} |" for k, v in last.items()]
        first = next((r for r in rows if any(k.startswith("train/") for k in r)), None)
        if first is not None and first is not last:
            lines += ["", "## First and last training rows", "", "| metric | first | last |", "|---|---|---|"]
            keys = [k for k in first if k.startswith("train/") and k in last]
            lines += [f"| {k} | {first[k]:.4g} | {last[k]:.4g} |" for k in keys]
    lines += ["", "![learning curves](learning_curves.png)", ""]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
