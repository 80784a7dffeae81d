"""Format versions of every file ufo writes, checked on load.

A reader that meets a newer (or unknown) version refuses it with a message saying which ufo wrote it, so a
cache, manifest, checkpoint or export is never half-understood.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ufo_core.errors import FormatVersionError

#: Current version of each file kind. Bump when the layout changes incompatibly.
FORMAT_VERSIONS: dict[str, int] = {
    "motion-cache": 3,  # 2: velocities differentiated at the source rate and smoothed, stored; 3: its SHA-256
    "manifest": 1,
    "robot-spec": 1,
    "report": 1,
    "checkpoint": 1,
    "export": 2,  # 2: control.colliders (the training model's collider style)
    "goal-poses": 1,
}


def stamp(kind: str) -> dict[str, Any]:
    """The header fields a writer puts into a file of this kind."""
    from ufo_core import __version__

    return {"format": kind, "format_version": FORMAT_VERSIONS[kind], "ufo_version": __version__}


def check(kind: str, header: dict[str, Any], source: str | Path) -> None:
    """Refuse a file that is not of `kind` or whose version this ufo cannot read."""
    found_kind = header.get("format")
    version = header.get("format_version")
    if found_kind != kind:
        raise FormatVersionError(f"{source}: expected a ufo '{kind}' file, found format={found_kind!r}")
    if version != FORMAT_VERSIONS[kind]:
        writer = header.get("ufo_version", "an unknown ufo")
        raise FormatVersionError(
            f"{source}: '{kind}' format version {version} (written by ufo {writer}); this ufo reads version "
            f"{FORMAT_VERSIONS[kind]}. Rebuild the file with this ufo (e.g. re-run `ufo data import`)."
        )
