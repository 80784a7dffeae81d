"""Checkpoint folders of a run: `checkpoints/step_<N>/` holding the agent, the trainer (counters, random
streams, environment), optionally the replay buffer, and the resolved config; `checkpoints/latest` names the
newest complete one. A checkpoint is written into a temporary folder and renamed when complete, so a run
killed while saving leaves the previous checkpoint intact and `latest` never points at a partial one.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from safetensors import SafetensorError

from ufo_core.config import atomic_write_text
from ufo_core.errors import UfoError
from ufo_core.train.state_io import load_state, save_state

LATEST = "latest"


class CheckpointError(UfoError):
    pass


def checkpoint_root(run_dir: Path) -> Path:
    return run_dir / "checkpoints"


def save_checkpoint(run_dir: Path, step: int, parts: dict[str, Any], config_yaml: str, *, keep: int) -> Path:
    root = checkpoint_root(run_dir)
    final = root / f"step_{step:012d}"
    tmp = root / f".{final.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, tree in parts.items():
        save_state(tmp / name, tree)
    (tmp / "config.yaml").write_text(config_yaml)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    atomic_write_text(root / LATEST, final.name + "\n")
    for old in sorted(p for p in root.glob("step_*") if p.is_dir())[:-keep]:
        shutil.rmtree(old)
    return final


def resolve_checkpoint(path: Path) -> Path:
    """A checkpoint folder from a run folder (its latest), a checkpoints folder, or a checkpoint itself."""
    for root in (path, checkpoint_root(path)):
        if (root / LATEST).is_file():
            target = root / (root / LATEST).read_text().strip()
            if not (target / "agent.json").is_file():
                raise CheckpointError(f"{root / LATEST} names {target.name}, which is missing or incomplete")
            return target
    if (path / "agent.json").is_file():
        return path
    raise CheckpointError(f"{path}: no checkpoint here (expected a run folder with checkpoints/latest, or a "
                          "checkpoint folder with agent.json). Train first with `ufo train`, or pass the right path.")


def load_part(checkpoint: Path, name: str, device) -> Any | None:
    """One part of a checkpoint, None when it was not saved (e.g. the replay buffer). A part that cannot be
    read (a truncated file, a disk that filled up, a file deleted by hand) is a CheckpointError that says which
    and what else the run keeps, never a reader's traceback."""
    if not (checkpoint / f"{name}.json").is_file():
        return None
    try:
        return load_state(checkpoint / name, device)
    except (OSError, ValueError, KeyError, SafetensorError) as exc:  # JSONDecodeError is a ValueError
        others = [p.name for p in sorted(checkpoint.parent.glob("step_*")) if p.is_dir() and p != checkpoint]
        hint = (f"the run also keeps {', '.join(others)}: evaluate or export that folder, or write its name into "
                f"{checkpoint.parent / LATEST} to resume from it" if others else
                "no other checkpoint is kept: retrain, or restore the file from a copy")
        raise CheckpointError(f"checkpoint {checkpoint} is damaged: its {name} part cannot be read "
                              f"({type(exc).__name__}: {exc}); {hint}") from None
