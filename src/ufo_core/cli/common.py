"""What every command shares: the console, bad-input handling and robot lookup."""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable
from functools import wraps
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from ufo_core.errors import NO_SPACE, UfoError
from ufo_core.progress import console  # noqa: F401  (one console for rows and progress bars)

err_console = Console(stderr=True)

#: set (to anything but "" or "0") for the traceback behind an error line, as `ufo --debug` asks
DEBUG_ENV = "UFO_DEBUG"
_debug_option = [False]  # `ufo --debug` of this invocation (set by the app's callback on every command)


def set_debug(on: bool) -> None:
    _debug_option[0] = on


def debugging() -> bool:
    return _debug_option[0] or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _fail(message: str) -> typer.Exit:
    """Print one red error line (the traceback above it when debugging) and return the exit to raise."""
    if debugging():
        traceback.print_exc()
    # the message is text, not markup: a path or a library's "[/file.cc:78]" must print as it is
    # soft_wrap: the terminal wraps long lines, so a URL or a command in the message copies whole
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, markup=True, soft_wrap=True)
    return typer.Exit(2)


def friendly(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Print a UfoError as one red line and exit 2, instead of a traceback: bad input is the user's to fix,
    and the message already says where and how. A disk that filled up (or a file over its size limit) is
    the same kind of error wherever it struck. The traceback is shown with `ufo --debug` or UFO_DEBUG=1."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UfoError as exc:
            raise _fail(str(exc)) from None
        except OSError as exc:
            if exc.errno not in NO_SPACE:
                raise
            where = f" writing {exc.filename}" if exc.filename else ""
            raise _fail(f"no space left{where} ({exc.strerror}): free space on that disk, or write elsewhere "
                        "(--out, UFO_CACHE_DIR)") from None

    return wrapper


def load_robot(name: str):
    """A registered robot by name, compiled and validated."""
    from ufo_core.registry import get_registry
    from ufo_core.robot.model import RobotModel

    return RobotModel.load(get_registry().robot(name))
