"""`ufo quickstart`: the data half of the quickstart, which needs no data and no training.

It builds the default motion set for a robot (synthesised, clearly labelled, or a manifest you give), imports
it through the same pipeline as real data and writes a report, so a new user sees what the agents will train
on. The training half is `make quickstart` (`ufo train --preset tiny`, then `ufo eval`), which writes
runs/quickstart; this command writes elsewhere by default so the two never mix in one folder.
"""

from __future__ import annotations

from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly, load_robot


@friendly
def quickstart(robot: str = typer.Option("g1", help="Registered robot."),
               manifest: Path = typer.Option(None, help="Use this data manifest instead of the synthetic default."),
               out: Path = typer.Option(Path("runs/motion-report"), help="Output folder."),
               control_hz: float = typer.Option(50.0)) -> None:
    """Import and inspect the default motion set on a robot and write a report (Markdown, JSON, plot)."""
    from ufo_core.motion.cache import MotionCache
    from ufo_core.motion.library import MotionLibrary
    from ufo_core.motion.manifest import DatasetEntry, Manifest
    from ufo_core.motion.report import write_report

    model = load_robot(robot)
    if manifest is None:
        library = MotionLibrary.synthetic(model, control_hz)
        title = f"Default (synthetic) motion set on {robot}"
        datasets = [DatasetEntry(name="synthetic", paths=["<synthesized>"])]
    else:
        spec, base = Manifest.read(manifest)
        library = MotionLibrary.from_manifest(spec, base, model, cache=MotionCache())
        title = f"Motion set {manifest} on {robot}"
        datasets = spec.datasets
    out.mkdir(parents=True, exist_ok=True)
    library.manifest(datasets).write(out / "manifest.yaml")
    paths = write_report(library, out, title=title)
    console.print(f"{len(library.clips)} clips on {robot}; report: {paths['markdown']} (plot {paths['plot']})")
