"""Benchmark: import the 40 LAFAN1 G1 clips (read, validate, resample to 50 Hz, FK, cache), cold and from
the cache, and append the result to docs/benchmarks.md.

Run from the repo root with ../shared beside it:  .venv/bin/python benchmarks/import_lafan1.py
"""

from __future__ import annotations

import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel

ROOT = Path(__file__).resolve().parents[1]
LAFAN = ROOT.parent / "shared" / "data" / "motions" / "lafan1_g1"


def main() -> None:
    robot = RobotModel.load(get_registry().robot("g1"))
    manifest = Manifest(robot="g1", datasets=[DatasetEntry(name="lafan1", paths=[str(LAFAN)], fps=30.0)])
    cache_dir = Path(tempfile.mkdtemp(prefix="ufo-bench-cache-"))
    try:
        cache = MotionCache(cache_dir)
        t0 = time.perf_counter()
        library = MotionLibrary.from_manifest(manifest, ROOT, robot, cache=cache)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        MotionLibrary.from_manifest(manifest, ROOT, robot, cache=cache)
        warm = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in cache_dir.rglob("*.npz"))
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)
    frames = sum(c.clip.num_frames for c in library.clips)
    cpu = platform.processor() or platform.machine()
    machine = f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"
    line = (f"| LAFAN1 G1 import, 40 clips → {frames} frames at 50 Hz | {machine} | cold {cold:.1f} s | "
            f"from cache {warm:.2f} s | cache {size / 1e6:.0f} MB |")
    print(line)
    with (ROOT / "docs" / "benchmarks.md").open("a") as fh:
        fh.write(line + "\n")


if __name__ == "__main__":
    main()
