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


def plot_learning_curves(metrics_csv: Path, out: Path, *, exclude: tuple[str, ...] = ("time/",)) -> Path | None:
    """One panel per logged metric against env steps; None when there is nothing to plot yet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_csv) if metrics_csv.exists() else []
    keys = [k for k in dict.fromkeys(k for r in rows for k in r) if k != STEP and not k.startswith(exclude)]
    if not rows or not keys:
        return None
    cols = min(4, len(keys))
    nrows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 2.8 * nrows), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        pts = [(r[STEP], r[key]) for r in rows if key in r]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="." if len(pts) < 30 else None)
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


def write_run_report(run_dir: Path, *, title: str, facts: dict[str, str], rows: list[dict[str, float]]) -> Path:
    """`report.md`: what ran, on what, and where it got to (the last row and the learning-curve plot)."""
    lines = [f"# {title}", "", *(f"- **{k}**: {v}" for k, v in facts.items()), ""]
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
