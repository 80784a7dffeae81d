"""Atomic replacement of a single file."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary sibling of `path` to write; on a clean exit it is renamed onto `path`, on an error it
    is removed and the error propagates.

    A reader, or a run that crashed half-way, then only ever sees the previous file or the complete new one,
    never a half-written one. The temporary name is hidden, keeps the suffix (ffmpeg picks the container from
    it) and carries the process id, so processes writing the same file at once do not share one temporary file.
    It lives in the same folder, so the rename never crosses file systems.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
