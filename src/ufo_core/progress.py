"""Progress bars for the long steps (training, evaluation, rendering) and rows that fit the terminal.

One console for all of them, so that a row printed while a bar is live lands above the bar instead of
through it. Bars draw only on a terminal: piped or redirected output (CI logs, `| tee`) gets the rows and
nothing else, not hundreds of redrawn bar lines.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

#: The console every command prints to (`ufo_core.cli.common` re-exports it).
console = Console()


@contextmanager
def progress_bar(
    description: str, total: int, *, unit: str, completed: int = 0, rate: Callable[[], str] | None = None
) -> Iterator[Callable[[int], None]]:
    """A bar with done/total (from `completed`, e.g. a resumed run's steps), elapsed time and ETA; yields
    `advance(n)`. `rate`, when given, returns extra text redrawn with the bar (e.g. updates/s). Off the
    terminal the bar is disabled and `advance` costs a method call."""
    columns = [
        TextColumn("{task.description}"),
        BarColumn(bar_width=24),
        MofNCompleteColumn(),
        TextColumn(unit),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[rate]}"),
    ]
    with Progress(*columns, console=console, disable=not console.is_terminal, transient=True) as bar:
        task = bar.add_task(description, total=total, completed=completed, rate="")

        def advance(n: int) -> None:
            bar.update(task, advance=n, rate=rate() if rate is not None else "")

        yield advance


def print_row(text: str) -> None:
    """Print one metrics row on one line: cut at the terminal's width (with an ellipsis) on a terminal,
    never wrapped when piped."""
    if console.is_terminal:
        console.print(text, highlight=False, no_wrap=True, overflow="ellipsis", crop=True)
    else:
        console.print(text, highlight=False, soft_wrap=True)  # rich would otherwise wrap at 80 columns
