"""`ufo data …`: inspect motion files, import them into a manifest and cache, report a motion set, fetch
public datasets."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer
from rich.progress import BarColumn, DownloadColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ufo_core.cli.common import console, friendly, load_robot
from ufo_core.errors import ConfigError, MotionDataError

if TYPE_CHECKING:
    from ufo_core.motion.manifest import DatasetEntry

app = typer.Typer(help="Motion data: inspect, import, report, fetch, retarget, check.", no_args_is_help=True)


@app.command("inspect")
@friendly
def inspect(files: list[Path] = typer.Argument(..., exists=True, help="Motion files (CSV, NPZ, PKL) or folders."),
            robot: str = typer.Option("g1", help="Registered robot the motions are for."),
            fps: float = typer.Option(None, help="Frame rate of files that do not state one."),
            control_hz: float = typer.Option(50.0, help="Rate the clips are resampled to.")) -> None:
    """Read and validate motion files and print what they hold. Writes nothing."""
    from ufo_core.motion.library import import_file
    from ufo_core.registry import get_registry

    fps, control_hz = _rate("--fps", fps), _control_rate(control_hz)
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
            spec: Path = typer.Option(None, help="A manifest whose `datasets` to import instead of SOURCES; "
                                                 "--fps, --weight, --test-only and --control-hz override it."),
            fps: list[str] = typer.Option([], help="Frame rate for files that state none: W for every dataset, "
                                                   "or NAME=W for one (repeatable)."),
            weight: list[str] = typer.Option([], help="NAME=W mixture weight (repeatable; default 1 each)."),
            test_only: list[str] = typer.Option([], help="Dataset NAME held out from training (repeatable)."),
            control_hz: float = typer.Option(None, help="Rate the clips are resampled to (default 50, or the "
                                                        "--spec manifest's)."),
            report: Path = typer.Option(None, help="Folder for a Markdown/JSON/plot report of the import.")) -> None:
    """Import motion sources for a robot: validate, resample, FK, cache; write a manifest.

    A dataset is named in --fps, --weight and --test-only by its name or, for a single-file dataset such as
    `walk.csv`, by the name without the suffix (`walk`) when no other dataset shares it."""
    from ufo_core.motion.cache import MotionCache
    from ufo_core.motion.library import MotionLibrary
    from ufo_core.motion.manifest import Manifest
    from ufo_core.motion.report import write_report

    if out.is_dir():
        raise typer.BadParameter(f"{out} is a folder; give the manifest's file name, e.g. {out / 'manifest.yaml'}",
                                 param_hint="'--out'")
    if control_hz is not None:
        _control_rate(control_hz)
    model = load_robot(robot)
    if spec is not None:
        if sources:
            raise typer.BadParameter("give SOURCES or --spec, not both")
        read, base = Manifest.read(spec)
        if read.robot != robot:
            raise typer.BadParameter(f"the manifest is for robot '{read.robot}', not '{robot}'")
        entries, hz = read.datasets, read.control_hz if control_hz is None else control_hz
    elif not sources:
        raise typer.BadParameter("give SOURCES or --spec")
    else:
        entries, hz, base = [_source_entry(arg) for arg in sources], control_hz or 50.0, Path.cwd()
    entries = _apply_options(entries, fps=fps, weight=weight, test_only=test_only)
    manifest = Manifest.from_data({"robot": robot, "control_hz": hz,
                                   "datasets": [e.model_dump() for e in entries]}, source=spec)
    files = [p for d in manifest.datasets for p in d.files(base, spec)]
    with _progress() as progress:
        task = progress.add_task("importing", total=len(files))
        library = MotionLibrary.from_manifest(manifest, base, model, cache=MotionCache(),
                                              on_file=lambda _: progress.advance(task))
    written = library.manifest(_rebased(manifest.datasets, base, out.parent)).write(out)
    console.print(f"imported {len(library.clips)} clips from {len(files)} files; wrote {written}")
    if report is not None:
        paths = write_report(library, report, title=f"Motion import for {robot}")
        console.print(f"report: {paths['markdown']}")


@app.command("report")
@friendly
def report(robot: str = typer.Option("g1", help="Registered robot."),
           manifest: Path = typer.Option(None, help="Use this data manifest instead of the synthetic default."),
           out: Path = typer.Option(Path("runs/motion-report"), help="Output folder."),
           control_hz: float = typer.Option(50.0)) -> None:
    """Import a motion set on a robot (default: its synthesised motions, no data needed) through the pipeline
    real data takes, and write a report of it (Markdown, JSON, plot): what the agents would train on."""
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


@app.command("retarget")
@friendly
def retarget(inputs: list[Path] = typer.Argument(..., exists=True, help="Motion files or folders of the source robot."),
             from_: str = typer.Option(..., "--from", help="Registered robot the inputs are for."),
             to: str = typer.Option(..., "--to", help="Registered robot to retarget to."),
             out: Path = typer.Option(..., help="Output folder: clips/, manifest.yaml, retarget_report.{json,md}."),
             fps: float = typer.Option(None, help="Frame rate of inputs that state none (LAFAN1 CSVs: 30)."),
             workers: int = typer.Option(None, min=1, help="Clips retargeted in parallel (default: one per core)."),
             name: str = typer.Option("retargeted", help="Dataset name in the manifest."),
             control_hz: float = typer.Option(50.0, help="Control rate written into the manifest."),
             max_self_penetration: float = typer.Option(0.02, help="Deepest self-contact (m) a clip may have."),
             max_median_foot_z: float = typer.Option(0.03, help="Median lowest foot point (m) above which a clip "
                                                                "floats."),
             max_skating: float = typer.Option(0.3, help="95th percentile of planted feet's sliding speed (m/s) "
                                                         "a clip may have.")) -> None:
    """Retarget motions between robots by keypoint inverse kinematics (mink) and write clips, a manifest for
    `ufo train --data` and a per-clip report (keypoint errors, joint limits, foot height, foot skating,
    self-penetration)."""
    from ufo_core.motion.plausibility import Thresholds
    from ufo_core.motion.retarget_batch import check_robots, default_workers, read_sources, retarget_batch

    fps, control_hz = _rate("--fps", fps), _control_rate(control_hz)
    check_robots(from_, to)
    paths = _expand(inputs)
    sources = read_sources(paths, load_robot(from_), fps=fps)
    thresholds = Thresholds(max_self_penetration_m=max_self_penetration, max_median_foot_z_m=max_median_foot_z,
                            max_skating_m_s=max_skating)
    frames = sum(s.clip.num_frames for s in sources)
    jobs = workers or default_workers(len(sources))
    console.print(f"retargeting {len(sources)} clips ({frames:,} frames) {from_} → {to} with {jobs} worker(s)")
    with _progress() as progress:
        task = progress.add_task("retargeting", total=frames)

        def done(result) -> None:
            progress.advance(task, result.frames)
            mark = "[green]ok[/]" if result.passed else "[yellow]fails checks[/]"
            progress.console.print(f"  {result.clip}: keypoint error mean {result.error_mean_m:.3f} m, max "
                                   f"{result.error_max_m:.3f} m, skating p95 "
                                   f"{result.plausibility['skating_p95_m_s']:.3f} m/s (source "
                                   f"{result.source_skating_p95_m_s:.3f}), {mark}")

        batch = retarget_batch(sources, from_, to, out, workers=jobs, control_hz=control_hz, dataset=name,
                               thresholds=thresholds, on_clip=done)
    failed = [c for c in batch.clips if not c.passed]
    for c in failed:
        console.print(f"[yellow]{c.clip} left out of the manifest:[/] {'; '.join(c.plausibility['failures'])}")
    if len(failed) < len(batch.clips):
        console.print(f"{len(batch.clips) - len(failed)} clips in {batch.manifest}; report {batch.report_md} "
                      f"({batch.wall_s:.0f} s)")
    else:
        console.print(f"[red]no clip passed the checks; no manifest written[/]; report {batch.report_md}")
        raise typer.Exit(1)


@app.command("export-synthetic")
@friendly
def export_synthetic(out: Path = typer.Argument(..., help="Folder for the CSV files (created)."),
                     robot: str = typer.Option("g1", "--robot", help="Registered robot."),
                     seconds: float = typer.Option(4.0, "--seconds", help="Length of each clip.", min=0.5),
                     fps: float = typer.Option(50.0, "--fps", help="Frame rate of the clips.", min=1.0,
                                               max=1000.0)) -> None:
    """Write the robot's embedded synthetic motions (what training falls back to without data) as CSV clips
    that `ufo deploy --source file:` and `goal:` (and `ufo data import`) read: a first deploy needs no dataset."""
    from ufo_core.motion.synth import synthesize_default_motions
    from ufo_core.motion.writer import write_csv

    model = load_robot(robot)
    out.mkdir(parents=True, exist_ok=True)
    for clip in synthesize_default_motions(model, fps=fps, seconds=seconds):
        console.print(str(write_csv(clip, model.spec, out / f"{clip.name.rpartition('/')[2]}.csv")))


@app.command("check")
@friendly
def check(files: list[Path] = typer.Argument(..., exists=True, help="Motion files or folders."),
          robot: str = typer.Option("g1", help="Registered robot the motions are for."),
          fps: float = typer.Option(None, help="Frame rate of files that do not state one."),
          max_limit_violation: float = typer.Option(1e-3, help="Largest joint excursion past a limit (rad)."),
          min_foot_z: float = typer.Option(-0.005, help="Deepest a foot may sink into the ground (m, ≤ 0)."),
          max_median_foot_z: float = typer.Option(0.03, help="Median lowest foot point above which a clip floats."),
          max_self_penetration: float = typer.Option(0.02, help="Deepest self-contact (m)."),
          max_skating: float = typer.Option(0.3, help="95th percentile of planted feet's sliding speed (m/s): a "
                                                      "foot counts as planted while its lowest point is within 5 mm "
                                                      "of the ground.")) -> None:
    """Check that motions are physically plausible on a robot: joint limits, feet on the ground (forward
    kinematics), planted feet not sliding (foot skating), no self-penetration. Exits 1 when a clip fails."""
    from ufo_core.motion.plausibility import Thresholds, measure
    from ufo_core.motion.validate import conform
    from ufo_core.registry import get_registry

    fps = _rate("--fps", fps)
    model = load_robot(robot)
    registry = get_registry()
    paths = _expand(files)
    thresholds = Thresholds(max_limit_violation_rad=max_limit_violation, min_foot_z_m=min_foot_z,
                            max_median_foot_z_m=max_median_foot_z, max_self_penetration_m=max_self_penetration,
                            max_skating_m_s=max_skating)
    table = Table("clip", "frames", "limit viol. max (rad)", "foot z min (m)", "foot z median (m)",
                  "skating mean / p95 (m/s)", "self-pen. max (m)", "result")
    failed = 0
    for path in paths:
        for raw in registry.motion_source_for(path).read(path, model.spec, fps=fps):
            result = measure(conform(raw, model)[0], model, thresholds)
            failed += not result.ok
            table.add_row(raw.name, str(result.frames), f"{result.limit_violation_max_rad:.4f}",
                          f"{result.foot_z_min_m:.4f}", f"{result.foot_z_median_m:.4f}",
                          f"{result.skating_mean_m_s:.3f} / {result.skating_p95_m_s:.3f}",
                          f"{result.self_penetration_max_m:.4f}",
                          "[green]ok[/]" if result.ok else "[red]" + "; ".join(result.failures) + "[/]")
    console.print(table)
    if failed:
        raise typer.Exit(1)


def _source_entry(arg: str) -> DatasetEntry:
    """The dataset of one SOURCES argument, NAME=PATH or PATH (named after its folder or file)."""
    from ufo_core.motion.manifest import DatasetEntry

    name, _, path = arg.rpartition("=") if "=" in arg else ("", "", arg)
    name = name or Path(path.rstrip("/")).name.split("*")[0].rstrip("._-") or "data"
    try:
        return DatasetEntry.from_data({"name": name, "paths": [str(Path(path).resolve())]})
    except ConfigError as exc:
        raise typer.BadParameter(f"'{arg}': dataset name '{name}': {exc.message}; name it NAME=PATH with "
                                 "letters, digits, '_', '.' and '-'", param_hint="SOURCES") from None


def _apply_options(entries: list[DatasetEntry], *, fps: list[str], weight: list[str],
                   test_only: list[str]) -> list[DatasetEntry]:
    """The datasets with --fps, --weight and --test-only applied. Each names an existing dataset (see
    `_dataset`), so a typo is an error instead of an option that silently does nothing."""
    names = [e.name for e in entries]
    every_rate: float | None = None
    rates: dict[str, float] = {}
    for text in fps:
        if "=" in text:
            key, value = _pair("--fps", text)
            rates[_dataset("--fps", key, names)] = _rate("--fps", value)
        else:
            every_rate = _rate("--fps", text)
    weights: dict[str, float] = {}
    for text in weight:
        key, value = _pair("--weight", text)
        weights[_dataset("--weight", key, names)] = _weight(value)
    held = {_dataset("--test-only", key, names) for key in test_only}
    out = []
    for e in entries:
        update = {"fps": rates.get(e.name, every_rate), "weight": weights.get(e.name),
                  "split": "test" if e.name in held else None}
        out.append(e.model_copy(update={k: v for k, v in update.items() if v is not None}))
    if (weight or test_only) and not any(e.split == "train" and e.weight > 0 for e in out):
        raise typer.BadParameter(f"no dataset is left for training: each of {names} is held out (--test-only) or "
                                 "has weight 0 (--weight); leave at least one in training with a weight > 0",
                                 param_hint="'--test-only' / '--weight'")
    return out


def _dataset(option: str, key: str, names: list[str]) -> str:
    """The dataset `key` names: its name, or the name less a motion-file suffix (`walk` for a single-file
    dataset `walk.csv`) when that is unambiguous. An exact name always wins."""
    if key in names:
        return key
    stems = [n for n in names if _stem(n) == key]
    if len(stems) == 1:
        return stems[0]
    if stems:
        raise typer.BadParameter(f"'{key}' may mean any of the datasets {stems}; give the full name",
                                 param_hint=f"'{option}'")
    raise typer.BadParameter(f"no dataset named '{key}'; the datasets are: {', '.join(names)}",
                             param_hint=f"'{option}'")


def _stem(name: str) -> str:
    """A dataset name less the motion-file suffix it ends in, if any."""
    from ufo_core.motion.files import motion_suffixes

    suffix = next((s for s in motion_suffixes() if name.lower().endswith(s)), "")
    return name[:len(name) - len(suffix)]


def _pair(option: str, text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise typer.BadParameter(f"expected NAME=VALUE, got '{text}'", param_hint=f"'{option}'")
    return key, value


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if np.isfinite(value) else None


def _rate(option: str, value: str | float | None) -> float | None:
    """A frame rate option, checked against the range validation accepts, so that a bad one is refused as the
    option it is, before any file is read."""
    from ufo_core.motion.validate import MAX_FPS, MIN_FPS

    if value is None:
        return None
    rate = _number(str(value))
    if rate is None or not MIN_FPS <= rate <= MAX_FPS:
        raise typer.BadParameter(f"'{value}' is not a frame rate: give frames per second in [{MIN_FPS:g}, "
                                 f"{MAX_FPS:g}]", param_hint=f"'{option}'")
    return rate


def _weight(text: str) -> float:
    value = _number(text)
    if value is None or value < 0:
        raise typer.BadParameter(f"'{text}' is not a mixture weight: give a finite number ≥ 0 (weights are "
                                 "normalised over the training datasets)", param_hint="'--weight'")
    return value


def _control_rate(value: float) -> float:
    if not (np.isfinite(value) and value > 0):
        raise typer.BadParameter(f"{value:g} is not a control rate: give a positive number of Hz (e.g. 50)",
                                 param_hint="'--control-hz'")
    return value


def _rebased(entries: list[DatasetEntry], base: Path, folder: Path) -> list[DatasetEntry]:
    """The entries with their relative paths rewritten for a manifest written to `folder`: a manifest's paths
    are relative to its own folder, which differs from the --spec manifest's when --out is elsewhere."""
    folder = folder.resolve()
    if folder == base.resolve():
        return entries

    def moved(pattern: str) -> str:
        full = Path(pattern).expanduser()
        return pattern if full.is_absolute() else os.path.relpath(base / full, folder)

    return [e.model_copy(update={"paths": [moved(p) for p in e.paths]}) for e in entries]


def _expand(paths: list[Path]) -> list[Path]:
    """Files as given, folders replaced by their motion files (the files a manifest takes from them). A folder
    without any is an error: a command that looked at nothing must not read as one that found nothing wrong."""
    from ufo_core.motion.files import motion_files_in, motion_suffixes

    out: list[Path] = []
    for p in paths:
        if not p.is_dir():
            out.append(p)
        elif inside := motion_files_in(p):
            out.extend(inside)
        else:
            raise MotionDataError(p, f"folder holds no motion files (looked for {', '.join(motion_suffixes())}, in "
                                     "subfolders too); give motion files or a folder that holds some")
    return out


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console)
