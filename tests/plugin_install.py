"""Install an example plugin as a user would (a wheel, into a folder of its own) and run `ufo` with or without
that folder on PYTHONPATH: what the template tests share.

The templates' READMEs have a user `pip install -e` them into the environment, so the tests hold either way:
`installed_here` says whether this environment has the template itself (then `ufo` lists it without the folder
too). With the folder on PYTHONPATH the wheel's copy wins: `importlib.metadata` keeps the first distribution
of a name on sys.path, and the folder comes before site-packages."""

from __future__ import annotations

import importlib.metadata as md
import os
import shutil
import subprocess
import sys
from pathlib import Path


def install_wheel(source: Path, root: Path) -> Path:
    """Build `source` (copied, so no build/ or egg-info lands in the repo) into a wheel and install it, not
    editable and without dependencies, into `root/site`; returns that folder."""
    copy = root / source.name
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("build", "dist", "*.egg-info", "__pycache__"))
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run([*pip[:3], "wheel", *pip[3:], "--no-deps", "--no-build-isolation", "--no-index",
                    "-w", str(root / "dist"), str(copy)], check=True, timeout=300)
    (wheel,) = (root / "dist").glob("*.whl")
    subprocess.run([*pip[:3], "install", *pip[3:], "--no-deps", "--no-build-isolation", "--no-index",
                    "--target", str(root / "site"), str(wheel)], check=True, timeout=300)
    return root / "site"


def installed_here(dist: str) -> bool:
    """Whether distribution `dist` is installed in this environment (the one `run_ufo` runs); call it while no
    wheel folder is on sys.path, or it finds the wheel's copy."""
    try:
        md.distribution(dist)
    except md.PackageNotFoundError:
        return False
    return True


def ufo_command(*args: str, cwd: Path, site: Path | None) -> dict:
    """subprocess keyword arguments for `python -m ufo_core ARGS` (one thread, a cache of its own), seeing
    the plugin only when `site` is given."""
    env = {**os.environ, "UFO_CACHE_DIR": str(cwd / "cache"), "COLUMNS": "200", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    if site is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    return {"args": [sys.executable, "-m", "ufo_core", *args], "cwd": cwd, "env": env, "text": True}


def run_ufo(*args: str, cwd: Path, site: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(**ufo_command(*args, cwd=cwd, site=site), capture_output=True, timeout=300)
