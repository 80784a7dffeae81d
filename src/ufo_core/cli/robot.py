"""`ufo robot …`: registered robots, MJCF inspection, draft specs for new robots, training models."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from ufo_core.cli.common import console, friendly, load_robot

app = typer.Typer(help="Robots: list, show, inspect an MJCF, draft a spec, fetch a model, build the training model.",
                  no_args_is_help=True)


@app.command("list")
@friendly
def list_robots() -> None:
    """Robots registered by installed plugins."""
    from ufo_core.registry import get_registry

    registry = get_registry()
    table = Table("robot", "joints", "description", "plugin")
    for name, spec in sorted(registry.items["robots"].items()):
        owner = next(p.distribution for p in registry.plugins if name in p.registered.get("robots", []))
        table.add_row(name, str(spec.num_joints), spec.description, owner)
    console.print(table)


@app.command("show")
@friendly
def show(name: str, validate: bool = typer.Option(True, help="Compile the MJCF and check the spec.")) -> None:
    """A robot's joints with limits and PD gains (derived from armature unless given)."""
    from ufo_core.registry import get_registry

    spec = get_registry().robot(name)
    robot = load_robot(name) if validate else None
    table = Table("#", "joint", "default", "lower", "upper", "effort", "vel", "armature", "Kp", "Kd",
                  "action scale", title=f"{spec.name}: {spec.description}")
    for i, j in enumerate(spec.joints):
        lo, hi = robot.joint_limits[i] if robot else (j.lower, j.upper)
        table.add_row(str(i), j.name, f"{j.default_pos:.3f}", _num(lo), _num(hi), f"{j.effort_limit:g}",
                      f"{j.velocity_limit:g}", f"{j.armature:g}", f"{spec.kp[i]:.3f}", f"{spec.kd[i]:.3f}",
                      f"{spec.action_scale[i]:.4f}")
    console.print(table)
    console.print(f"key bodies: {spec.key_bodies.by_role()}")
    if robot:
        console.print(f"MJCF: {robot.mjcf_path}  (validated)")


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


@app.command("inspect")
@friendly
def inspect(mjcf: Path = typer.Argument(..., exists=True, dir_okay=False, help="An MJCF (.xml) file.")) -> None:
    """Print an MJCF's joints, bodies, actuators and geoms."""
    from ufo_core.robot.draft import format_summary, inspect_model

    console.print(format_summary(inspect_model(mjcf)), highlight=False, markup=False)


@app.command("init")
@friendly
def init(mjcf: Path = typer.Argument(..., exists=True, dir_okay=False), name: str = typer.Option(...),
         out: Path = typer.Option(None, help="Where to write the draft YAML (default: NAME.yaml).")) -> None:
    """Draft a robot spec YAML from an MJCF for a human to review (joint order, key bodies, gains)."""
    from ufo_core.robot.draft import draft_spec, write_draft

    spec, warnings = draft_spec(mjcf, name)
    out = out or Path(f"{name}.yaml")
    write_draft(spec, warnings, out)
    for w in warnings:
        console.print(f"[yellow]review:[/] {w}")
    console.print(f"wrote draft spec {out} ({spec.num_joints} joints); review it, then set review_status: reviewed")


@app.command("fetch")
@friendly
def fetch(name: str = typer.Argument(..., help="A registered robot that ufo can download (see `ufo robot list`)."),
          dest: Path = typer.Option(None, help="Root folder (default $UFO_ROBOT_DIR or ~/.cache/ufo/robots); "
                                               "ufo finds the model there only if UFO_ROBOT_DIR names it too."),
          mirror: str = typer.Option(None, help="Mirror replacing the source (http, https or file URL) of the "
                                                "folder that holds the MJCF, e.g. file:///PATH/booster_assets/"
                                                "robots/K1 for booster-k1, not the repository's root.")) -> None:
    """Download a robot's MJCF and meshes at a pinned commit and check every file's SHA-256."""
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeElapsedColumn

    from ufo_core.errors import ConfigError
    from ufo_core.registry import get_registry
    from ufo_core.robot.fetch import fetch_robot

    spec = get_registry().robot(name)
    download = spec.mjcf.download
    if download is None:
        raise ConfigError(f"robot '{name}' has no download description. {spec.mjcf.hint}".strip(), field="mjcf")
    with Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TimeElapsedColumn(),
                  console=console) as progress:
        task = progress.add_task(f"fetching {name}", total=None)
        mjcf = fetch_robot(name, download, dest, base_url=mirror,
                           progress=lambda done, total: progress.update(task, completed=done, total=total))
    console.print(f"{name}: {mjcf} ({download.repo} @ {download.commit[:8]}, {download.license})")


@app.command("simplify")
@friendly
def simplify(name: str = typer.Argument(..., help="A registered robot."),
             out: Path = typer.Option(Path("runs/models"), help="Folder for the training MJCF.")) -> None:
    """Write the training model: mesh colliders replaced by fitted primitives, visual meshes dropped."""
    from ufo_core.robot.simplify import simplify_collisions

    robot = load_robot(name)
    simplified = simplify_collisions(robot.mjcf_path)
    path = simplified.write(out / name)
    console.print(simplified.report.format(), highlight=False, markup=False)
    console.print(f"wrote {path}")
