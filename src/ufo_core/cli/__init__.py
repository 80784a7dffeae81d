"""The `ufo` command line (typer): one module per command group."""
