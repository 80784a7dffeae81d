"""Checkpoint folders of a run: `checkpoints/step_<N>/` holding the agent, the trainer (counters, random
streams, environment), optionally the replay buffer, and the resolved config; `checkpoints/latest` names the
newest complete one. A checkpoint is written into a temporary folder and renamed when complete, so a run
killed while saving leaves the previous checkpoint intact and `latest` never points at a partial one.

`checkpoint.json` holds the SHA-256 of every other file of the checkpoint. Resume, evaluation and export all
load through `resolve_checkpoint` and `load_part`, which check each file before reading it: flipped bytes in
a tensor file would otherwise load as wrong weights or optimizer moments without a word. A damaged
checkpoint is refused naming the file, and the error names the newest other checkpoint that checks out.
(Checkpoints written before this file existed load unchecked.)
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from safetensors import SafetensorError

from ufo_core import formats
from ufo_core.config import atomic_write_text
from ufo_core.download import sha256_of
from ufo_core.errors import NO_SPACE, UfoError
from ufo_core.train.state_io import load_state, save_state

LATEST = "latest"
CHECKSUMS = "checkpoint.json"


class CheckpointError(UfoError):
    pass


def checkpoint_root(run_dir: Path) -> Path:
    return run_dir / "checkpoints"


def save_checkpoint(run_dir: Path, step: int, parts: dict[str, Any], config_yaml: str, *, keep: int) -> Path:
    root = checkpoint_root(run_dir)
    final = root / f"step_{step:012d}"
    tmp = root / f".{final.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        for name, tree in parts.items():
            save_state(tmp / name, tree)
        (tmp / "config.yaml").write_text(config_yaml)
        files = {p.name: sha256_of(p) for p in sorted(tmp.iterdir()) if p.is_file()}
        (tmp / CHECKSUMS).write_text(json.dumps({**formats.stamp("checkpoint"), "sha256": files}, indent=1))
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.errno not in NO_SPACE:
            raise
        kept = (root / LATEST).read_text().strip() if (root / LATEST).is_file() else None
        raise CheckpointError(f"no space to write checkpoint {final.name} in {root} ({exc.strerror}); "
                              + (f"{kept} is intact: free space on that disk and continue with `ufo train --resume "
                                 f"{run_dir}`" if kept else "free space on that disk and train again")) from None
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
            _check_files(target, "config", ["config.yaml"])
            return target
    if (path / "agent.json").is_file():
        _check_files(path, "config", ["config.yaml"])
        return path
    raise CheckpointError(f"{path}: no checkpoint here (expected a run folder with checkpoints/latest, or a "
                          "checkpoint folder with agent.json). Train first with `ufo train`, or pass the right path.")


def load_part(checkpoint: Path, name: str, device) -> Any | None:
    """One part of a checkpoint, None when it was not saved (e.g. the replay buffer). A part that cannot be
    read (a truncated file, a disk that filled up, a file deleted by hand) is a CheckpointError that says which
    and what else the run keeps, never a reader's traceback."""
    if not (checkpoint / f"{name}.json").is_file():
        return None
    _check_files(checkpoint, f"{name} part", [f"{name}.json", f"{name}.safetensors"])
    try:
        return load_state(checkpoint / name, device)
    except (OSError, ValueError, KeyError, SafetensorError) as exc:  # JSONDecodeError is a ValueError
        raise CheckpointError(f"checkpoint {checkpoint} is damaged: its {name} part cannot be read "
                              f"({type(exc).__name__}: {exc}); {_other_checkpoints(checkpoint)}") from None


def _damaged_files(checkpoint: Path, names: list[str] | None = None) -> list[str]:
    """The files among `names` (default: all it lists) whose SHA-256 differs from `checkpoint.json`'s, or
    that are missing; none for a checkpoint written before checksums (it has no such file)."""
    listing = checkpoint / CHECKSUMS
    if not listing.is_file():
        return []
    try:
        expected = json.loads(listing.read_text())["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return [CHECKSUMS]
    names = list(expected) if names is None else [n for n in names if n in expected or (checkpoint / n).exists()]
    return [n for n in names if n not in expected or not (checkpoint / n).is_file()
            or sha256_of(checkpoint / n) != expected[n]]


def _check_files(checkpoint: Path, what: str, names: list[str]) -> None:
    bad = _damaged_files(checkpoint, names)
    if bad:
        raise CheckpointError(f"checkpoint {checkpoint} is damaged: its {what} ({', '.join(bad)}) does not match "
                              f"the SHA-256 recorded in its {CHECKSUMS} (a disk error, or a file changed by hand), "
                              f"so it is not loaded; {_other_checkpoints(checkpoint)}")


def _other_checkpoints(checkpoint: Path) -> str:
    """What to use instead of a damaged checkpoint: the newest other one of the run whose files all check out."""
    others = sorted((p for p in checkpoint.parent.glob("step_*") if p.is_dir() and p != checkpoint), reverse=True)
    good = next((p for p in others if (p / "agent.json").is_file() and not _damaged_files(p)), None)
    if good is None:
        return ("no other good checkpoint is kept: retrain, or restore the file from a copy" if not others else
                f"the run's other checkpoints ({', '.join(p.name for p in others)}) are damaged too: retrain, or "
                "restore the files from a copy")
    return (f"the previous good checkpoint is {good}: evaluate or export that folder, or resume from it with "
            f"`echo {good.name} > {checkpoint.parent / LATEST}` and `ufo train --resume {checkpoint.parent.parent}`")
