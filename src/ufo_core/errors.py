"""Error types that carry enough context (file, field, row, column) for a user to fix their input."""

from __future__ import annotations

from pathlib import Path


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
            loc.append(f"column {column}")
        super().__init__(f"{', '.join(loc)}: {message}")


class FormatVersionError(UfoError):
    """A file ufo wrote has a format version this ufo cannot read."""


class PluginError(UfoError):
    """A plugin failed to load or registered something invalid."""


class UnsupportedTaskError(UfoError, NotImplementedError):
    """An agent has no latent for this kind of task (e.g. TeCH and reward prompting). Evaluation skips the
    suite and says why; a prompt reports it as bad input."""
