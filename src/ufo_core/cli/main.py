"""The `ufo` command: sub-commands are registered here and live one group per module."""

from __future__ import annotations

import typer

from ufo_core import __version__
from ufo_core.cli import data, robot, sim
from ufo_core.cli.common import DEBUG_ENV, err_console, set_debug
from ufo_core.cli.deploy import deploy
from ufo_core.cli.eval import evaluate, prompt
from ufo_core.cli.export import export
from ufo_core.cli.plugins import plugins
from ufo_core.cli.quickstart import quickstart
from ufo_core.cli.train import train
from ufo_core.versions import simulator_line

app = typer.Typer(
    help="ufo: unsupervised RL for humanoid whole-body control. Robots, algorithms and data formats are plugins.",
    no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False,
)
app.add_typer(robot.app, name="robot")
app.add_typer(data.app, name="data")
app.add_typer(sim.app, name="sim")
app.command("plugins")(plugins)
app.command("quickstart")(quickstart)
app.command("train")(train)
app.command("eval")(evaluate)
app.command("prompt")(prompt)
app.command("export")(export)
app.command("deploy")(deploy)


def _version(value: bool) -> None:
    if value:
        print(f"ufo {__version__}\n{simulator_line()}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print ufo's and the simulator stack's versions."),
         debug: bool = typer.Option(False, "--debug", help=f"Show the traceback behind an error line (or set "
                                                          f"{DEBUG_ENV}=1).")) -> None:
    """Errors on bad input are one line naming the cause and the fix, with exit code 2."""
    set_debug(debug)
    err_console.print(f"[dim]ufo {__version__} · {simulator_line()}[/]", highlight=False)
