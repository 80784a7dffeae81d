"""Error types that carry enough context (file, field, row, column) for a user to fix their input."""

from __future__ import annotations

import errno
import reprlib
from pathlib import Path
from typing import Any

_short = reprlib.Repr()
_short.maxlevel, _short.maxtuple, _short.maxlist, _short.maxdict, _short.maxset = 2, 4, 4, 4, 4
_short.maxstring, _short.maxother, _short.maxlong = 60, 40, 40
MAX_MESSAGE_CHARS = 2000
#: OSError numbers of a disk that is full or a file over its size limit: the user frees space, ufo is not at fault.
NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def shorten(value: Any, limit: int = 120) -> str:
    """A bounded rendering of a value taken from a file, for an error message: strings are cut, containers
    are shown a few levels and items deep. `str()` of a pickled structure can be exponentially long (shared
    nested tuples), so messages never call it on file content."""
    text = value if isinstance(value, str) else _short.repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


class UfoError(Exception):
    """Base class of every error ufo raises on bad input; the CLI prints these without a traceback."""


class ConfigError(UfoError):
    """A config or spec field is wrong. `field` is the dotted path of the offending field."""

    def __init__(self, message: str, *, field: str | None = None, source: str | Path | None = None):
        self.message = message
        self.field = field
        self.source = str(source) if source is not None else None
        where = " ".join(p for p in (f"in {self.source}" if self.source else "",
                                      f"field '{field}'" if field else "") if p)
        super().__init__(f"{where}: {message}" if where else message)


class MotionDataError(UfoError):
    """A motion file is malformed. Names the file and, where known, the row and column (1-based)."""

    def __init__(self, path: str | Path, message: str, *, row: int | None = None, column: int | str | None = None):
        self.path = str(path)
        self.row = row
        self.column = column
        loc = [self.path]
        if row is not None:
            loc.append(f"row {row}")
        if column is not None:
            loc.append(f"column {shorten(column, 80)}")
        # a message quotes names from the file: one line of a terminal, however many the file holds
        super().__init__(shorten(f"{', '.join(loc)}: {message}", MAX_MESSAGE_CHARS))


class FormatVersionError(UfoError):
    """A file ufo wrote has a format version this ufo cannot read."""


class PluginError(UfoError):
    """A plugin failed to load or registered something invalid."""


class UnsupportedTaskError(UfoError, NotImplementedError):
    """An agent has no latent for this kind of task (e.g. TeCH and reward prompting). Evaluation skips the
    suite and says why; a prompt reports it as bad input."""
