"""`ufo data …`: inspect motion files, import them into a manifest and cache, fetch public datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.progress import BarColumn, DownloadColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ufo_core.cli.common import console, friendly, load_robot

app = typer.Typer(help="Motion data: inspect, import, fetch.", no_args_is_help=True)


@app.command("inspect")
@friendly
def inspect(files: list[Path] = typer.Argument(..., exists=True, help="Motion files (CSV, NPZ, PKL) or folders."),
            robot: str = typer.Option("g1", help="Registered robot the motions are for."),
            fps: float = typer.Option(None, help="Frame rate of files that do not state one."),
            control_hz: float = typer.Option(50.0, help="Rate the clips are resampled to.")) -> None:
    """Read and validate motion files and print what they hold. Writes nothing."""
    from ufo_core.motion.library import import_file
    from ufo_core.registry import get_registry

    model = load_robot(robot)
    registry = get_registry()
    paths = _expand(files)
    table = Table("file", "clip", "fps", "frames", "seconds", "limit viol. %", "foot z median (m)", "foot z min (m)")
    with _progress() as progress:
        task = progress.add_task("inspecting", total=len(paths))
        for path in paths:
            _, _, clips = import_file(path, model, source=registry.motion_source_for(path), fps=fps,
                                      control_hz=control_hz, cache=None)
            for c in clips:
                low = c.bodies.lowest_foot_z
                table.add_row(path.name, c.clip.name, f"{c.report.fps:g}", str(c.report.frames),
                              f"{c.report.seconds:.2f}", f"{c.report.limit_violation_pct:.2f}",
                              f"{float(np.median(low)):.4f}", f"{float(low.min()):.4f}")
            progress.advance(task)
    console.print(table)


@app.command("import")
@friendly
def import_(sources: list[str] = typer.Argument(None, help="Files, folders or globs; each argument is one dataset, "
                                                           "named NAME=PATH or after the folder."),
            robot: str = typer.Option("g1"),
            out: Path = typer.Option(Path("manifest.yaml"), help="Manifest to write."),
            spec: Path = typer.Option(None, help="A manifest whose `datasets` to import instead of SOURCES."),
            fps: list[str] = typer.Option([], help="Frame rate for files that state none: W for every dataset, "
                                                   "or NAME=W for one (repeatable)."),
            weight: list[str] = typer.Option([], help="NAME=W mixture weight (repeatable; default 1 each)."),
            test_only: list[str] = typer.Option([], help="Dataset NAME held out from training (repeatable)."),
            control_hz: float = typer.Option(50.0),
            report: Path = typer.Option(None, help="Folder for a Markdown/JSON/plot report of the import.")) -> None:
    """Import motion sources for a robot: validate, resample, FK, cache; write a manifest."""
    from ufo_core.motion.cache import MotionCache
    from ufo_core.motion.library import MotionLibrary
    from ufo_core.motion.manifest import DatasetEntry, Manifest
    from ufo_core.motion.report import write_report

    model = load_robot(robot)
    if spec is not None:
        manifest, base = Manifest.read(spec)
    else:
        if not sources:
            raise typer.BadParameter("give SOURCES or --spec")
        weights = dict(_pair(w) for w in weight)
        rates = dict(_pair(f) if "=" in f else ("*", f) for f in fps)
        entries = []
        for arg in sources:
            name, _, path = arg.rpartition("=") if "=" in arg else ("", "", arg)
            name = name or Path(path.rstrip("/")).name.split("*")[0].rstrip("._-") or "data"
            rate = rates.get(name, rates.get("*"))
            entries.append(DatasetEntry(name=name, paths=[str(Path(path).resolve())],
                                        fps=float(rate) if rate is not None else None,
                                        weight=float(weights.get(name, 1.0)),
                                        split="test" if name in test_only else "train"))
        manifest, base = Manifest(robot=robot, control_hz=control_hz, datasets=entries), Path.cwd()
    if manifest.robot != robot:
        raise typer.BadParameter(f"the manifest is for robot '{manifest.robot}', not '{robot}'")
    files = [p for d in manifest.datasets for p in d.files(base)]
    with _progress() as progress:
        task = progress.add_task("importing", total=len(files))
        library = MotionLibrary.from_manifest(manifest, base, model, cache=MotionCache(),
                                              on_file=lambda _: progress.advance(task))
    written = library.manifest(manifest.datasets).write(out)
    console.print(f"imported {len(library.clips)} clips from {len(files)} files; wrote {written}")
    if report is not None:
        paths = write_report(library, report, title=f"Motion import for {robot}")
        console.print(f"report: {paths['markdown']}")


@app.command("fetch")
@friendly
def fetch(name: str = typer.Argument(None, help="Dataset name (see --list)."),
          list_: bool = typer.Option(False, "--list", help="List the datasets ufo can fetch."),
          dest: Path = typer.Option(None, help="Root folder (default $UFO_DATA_DIR or ~/.cache/ufo/datasets)."),
          mirror: str = typer.Option(None, help="Mirror URL replacing the source (http, https or file).")) -> None:
    """Download a public motion dataset at a pinned commit and check every file's SHA-256."""
    from ufo_core.motion.datasets import fetch_dataset, list_datasets

    if list_ or name is None:
        table = Table("dataset", "robot", "files", "MB", "license")
        for d in list_datasets():
            table.add_row(d.name, d.robot, str(len(d.files)), f"{d.total_bytes / 1e6:.1f}", d.license)
        console.print(table)
        return
    with Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TimeElapsedColumn(),
                  console=console) as progress:
        task = progress.add_task(f"fetching {name}", total=None)
        result = fetch_dataset(name, dest, base_url=mirror,
                               progress=lambda done, total: progress.update(task, completed=done, total=total))
    console.print(f"{name}: {len(result.downloaded)} downloaded, {len(result.skipped)} already present, "
                  f"in {result.directory}")


def _pair(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep:
        raise typer.BadParameter(f"expected NAME=VALUE, got '{text}'")
    return key, value


def _expand(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        out.extend(sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in {".csv", ".npz", ".pkl"})
                   if p.is_dir() else [p])
    return out


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console)
