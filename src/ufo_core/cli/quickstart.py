"""`ufo quickstart`: what `make quickstart` runs, the main job on the embedded default in minutes on a CPU.

A short FB training run (tiny preset) of the G1 on its synthesised motions, then its zero-shot evaluation
with one video: `ufo train --algo fb --robot g1 --preset tiny --out runs/quickstart`, then `ufo eval
runs/quickstart --videos 1`. Each runs as its own process, exactly as typed, so what a user sees here is what
those commands do. (The motion-set report that this command used to write is `ufo data report`.)
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import typer

from ufo_core.cli.common import console

#: Where the quickstart's run goes (`make quickstart` clears it first).
QUICKSTART_RUN = Path("runs/quickstart")


def quickstart_commands(out: Path) -> list[list[str]]:
    """The `ufo` commands of the quickstart, in order."""
    return [["train", "--algo", "fb", "--robot", "g1", "--preset", "tiny", "--out", str(out)],
            ["eval", str(out), "--videos", "1"]]


def quickstart(out: Path = typer.Option(QUICKSTART_RUN, help="Run folder; it must not hold a run yet.")) -> None:
    """Train FB on the G1 for 20k env steps (tiny preset, synthesised motions, CPU) and evaluate it against
    an untrained and a stand-still policy, with one video: the whole pipeline in minutes. Runs `ufo train`,
    then `ufo eval`, as `make quickstart` does."""
    walls = []
    for args in quickstart_commands(out):
        console.print(f"[bold]$ ufo {' '.join(args)}[/]", highlight=False)
        started = time.monotonic()
        code = subprocess.run([sys.executable, "-m", "ufo_core", *args]).returncode
        if code:
            raise typer.Exit(code)
        walls.append(f"ufo {args[0]} {_minutes(time.monotonic() - started)}")
    console.print(f"quickstart done in {', '.join(walls)}: {out}/eval/ holds the report", highlight=False)


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"
