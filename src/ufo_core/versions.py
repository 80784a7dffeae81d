"""The simulator stack ufo was tested with, and what is installed. Printed at start-up, because a
mujoco / mujoco-warp / warp-lang mismatch shows up as silently different physics, not as an error."""

from __future__ import annotations

import importlib.metadata as md

TESTED = {"mujoco": "4.0.1", "mujoco-warp": "4.0.0", "warp-lang": "1.19.0"}


def installed(package: str) -> str | None:
    try:
        return md.version(package)
    except md.PackageNotFoundError:
        return None


def simulator_line() -> str:
    """e.g. 'mujoco 4.0.1 · mujoco-warp 4.0.0 · warp-lang (not installed; tested 1.19.0)'."""
    parts = []
    for pkg, tested in TESTED.items():
        have = installed(pkg)
        if have == tested:
            parts.append(f"{pkg} {have}")
        elif have is None:
            parts.append(f"{pkg} (not installed; tested {tested})")
        else:
            parts.append(f"{pkg} {have} (UNTESTED; tested {tested})")
    return " · ".join(parts)
