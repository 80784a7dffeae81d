"""Which files of a folder are motion files: those whose name ends in a suffix that a registered motion source
reads. Manifests and the `ufo data` commands both ask here, so a folder holds the same clips for every command,
and a plugin's new format is picked up from folders without further changes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from ufo_core.errors import MotionDataError


def motion_suffixes() -> tuple[str, ...]:
    """Every suffix the registered motion sources read, lower case and sorted (e.g. .csv, .npz, .pickle, .pkl)."""
    from ufo_core.registry import get_registry

    sources = get_registry().items["motion_sources"].values()
    return tuple(sorted({s.lower() for source in sources for s in source.suffixes}))


def motion_files_in(folder: Path) -> list[Path]:
    """The motion files in `folder` and below, sorted. Hidden files are left out: an interrupted atomic write
    leaves a hidden partial file behind, and editors keep hidden swap files.

    A folder is a boundary: a motion file that is a symbolic link (or lies under one) resolving outside it is
    refused, so a folder from elsewhere cannot make ufo read, and quote in errors, a file of the user's it
    points at. A FIFO, device or socket with a motion suffix is refused too: reading one blocks."""
    suffixes = motion_suffixes()
    root = folder.resolve()
    found = []
    for path in folder.rglob("*"):
        if path.name.startswith(".") or not path.name.lower().endswith(suffixes):
            continue
        target = path.resolve()
        if not target.is_relative_to(root):
            raise MotionDataError(path, f"is a symbolic link to a file outside {folder}; ufo reads only files "
                                        "inside a motion folder: copy the file in, or name it in the dataset's paths")
        try:
            mode = os.stat(target).st_mode
        except OSError:
            raise MotionDataError(path, "is a broken symbolic link; remove it or restore its target") from None
        if stat.S_ISDIR(mode):
            continue  # a folder named like a file; its files are listed on their own
        if not stat.S_ISREG(mode):
            raise MotionDataError(path, "is not a regular file (a FIFO, device or socket); remove it from the "
                                        "motion folder")
        found.append(path)
    return sorted(found)
