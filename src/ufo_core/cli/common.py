"""What every command shares: the console, bad-input handling and robot lookup."""

from __future__ import annotations

from collections.abc import Callable
from functools import wraps
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from ufo_core.errors import UfoError
from ufo_core.progress import console  # noqa: F401  (one console for rows and progress bars)

err_console = Console(stderr=True)


def friendly(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Print a UfoError as one red line and exit 2, instead of a traceback: bad input is the user's to fix,
    and the message already says where and how."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UfoError as exc:
            # the message is text, not markup: a path or a library's "[/file.cc:78]" must print as it is
            # soft_wrap: the terminal wraps long lines, so a URL or a command in the message copies whole
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, markup=True,
                              soft_wrap=True)
            raise typer.Exit(2) from None

    return wrapper


def load_robot(name: str):
    """A registered robot by name, compiled and validated."""
    from ufo_core.registry import get_registry
    from ufo_core.robot.model import RobotModel

    return RobotModel.load(get_registry().robot(name))
