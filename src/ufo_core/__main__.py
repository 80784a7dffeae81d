"""`python -m ufo_core` is the `ufo` command."""

from ufo_core.cli.main import app

app(prog_name="ufo")
