"""Checkpoints of several ranks: each rank > 0 writes its own part before rank 0 commits the checkpoint."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from ufo_core.train.checkpoint import checkpoint_root
from ufo_core.train.state_io import save_state

#: where ranks > 0 keep their part of each checkpoint, under checkpoints/
RANKS_DIR = "ranks"


def rank_folder(checkpoint: Path, rank: int) -> Path:
    """Where rank `rank` > 0 keeps its part of `checkpoint` (checkpoints/step_N)."""
    return checkpoint.parent / RANKS_DIR / checkpoint.name / f"rank{rank}"


def save_rank_part(run_dir: Path, step: int, rank: int, parts: dict[str, Any]) -> None:
    """Write rank `rank`'s parts, complete or not at all (temporary folder, then rename), before rank 0
    commits the checkpoint: `checkpoints/latest` then never names a checkpoint with a rank part missing."""
    final = rank_folder(checkpoint_root(run_dir) / f"step_{step:012d}", rank)
    tmp = final.with_name(f".{final.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, tree in parts.items():
        save_state(tmp / name, tree)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)


def prune_rank_parts(run_dir: Path) -> None:
    """Drop the rank parts of checkpoints that no longer exist (rank 0 keeps `keep_checkpoints`)."""
    root = checkpoint_root(run_dir)
    for folder in (root / RANKS_DIR).glob("step_*"):
        if not (root / folder.name).is_dir():
            shutil.rmtree(folder)
