"""Which files of a folder are motion files: those whose name ends in a suffix that a registered motion source
reads. Manifests and the `ufo data` commands both ask here, so a folder holds the same clips for every command,
and a plugin's new format is picked up from folders without further changes."""

from __future__ import annotations

from pathlib import Path


def motion_suffixes() -> tuple[str, ...]:
    """Every suffix the registered motion sources read, lower case and sorted (e.g. .csv, .npz, .pickle, .pkl)."""
    from ufo_core.registry import get_registry

    sources = get_registry().items["motion_sources"].values()
    return tuple(sorted({s.lower() for source in sources for s in source.suffixes}))


def motion_files_in(folder: Path) -> list[Path]:
    """The motion files in `folder` and below, sorted. Hidden files are left out: an interrupted atomic write
    leaves a hidden partial file behind, and editors keep hidden swap files."""
    suffixes = motion_suffixes()
    return sorted(p for p in folder.rglob("*")
                  if p.is_file() and not p.name.startswith(".") and p.name.lower().endswith(suffixes))
