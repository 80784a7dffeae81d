"""The memory budget of every motion reader: what a file may declare before anything is allocated for it.

A motion file from the internet is untrusted: a 66-byte pickle can ask numpy for gigabytes, an NPZ header can
declare any shape, a zip member can inflate a thousandfold. Readers check the sizes a file *declares* against
these limits first, so a hostile file is refused by name with a bounded amount of memory. The limits are far
above real data: the longest public clips are minutes at 30-120 fps (tens of thousands of frames) of a few
dozen joints.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import Any

from ufo_core.errors import MotionDataError, shorten

MAX_FRAMES = 1_000_000  # 9 h at 30 fps, 16 min at the 1000 fps ceiling of validation
MAX_VALUES_PER_FRAME = 4096  # joints, or bodies x 3 / x 4 (mjlab body arrays), per frame
MAX_FILE_BYTES = 512 << 20  # a file, and every array of one file together (as stored)
MAX_CSV_LINE_CHARS = 1 << 16  # 1024 columns of 64 characters
MAX_INFLATION = 100  # uncompressed / compressed size of one NPZ member beyond ...
INFLATION_FLOOR = 64 << 20  # ... this uncompressed size (small members may compress well: a constant fps)

LIMITS_HINT = (f"ufo reads at most {MAX_FRAMES:,} frames of {MAX_VALUES_PER_FRAME} values and "
               f"{MAX_FILE_BYTES >> 20} MiB of arrays per file; split the clip, or it is not a motion file")

class ArrayBudget:
    """The arrays one file may allocate: each is checked by its declared shape and item size, and all of a
    file's together against `MAX_FILE_BYTES`."""

    def __init__(self) -> None:
        self.used = 0

    def take(self, shape: Any, itemsize: int, what: str) -> str | None:
        """Reserve an array of `shape`; the reason it is refused, or None when it fits."""
        try:
            dims = tuple(int(d) for d in (shape if isinstance(shape, tuple | list) else (shape,)))
        except (TypeError, ValueError, OverflowError):
            return f"{what} has an invalid shape {shorten(shape)}"
        if len(dims) > 8 or any(d < 0 for d in dims):
            return f"{what} has an invalid shape {shorten(dims)}"
        frames = dims[0] if dims else 1
        per_frame = math.prod(dims[1:])
        size = frames * per_frame * max(int(itemsize), 1)
        if frames > MAX_FRAMES or per_frame > MAX_VALUES_PER_FRAME or self.used + size > MAX_FILE_BYTES:
            return f"{what} declares shape {dims} ({size / 2**20:,.0f} MiB); {LIMITS_HINT}"
        self.used += size
        return None

    def check(self, path: Path, shape: Any, itemsize: int, what: str) -> None:
        """`take`, raising the refusal as a MotionDataError naming the file."""
        reason = self.take(shape, itemsize, what)
        if reason is not None:
            raise MotionDataError(path, reason)


def regular_file_size(path: Path) -> int:
    """The size of `path`, refused unless it is a regular file within `MAX_FILE_BYTES`: reading a FIFO or a
    device named as a clip would block or never end, and a file is read whole."""
    try:
        info = os.stat(path)
    except OSError as exc:
        raise MotionDataError(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(info.st_mode):
        raise MotionDataError(path, "is not a regular file (a FIFO, device, socket or folder); name the motion file "
                                    "itself")
    if info.st_size > MAX_FILE_BYTES:
        raise MotionDataError(path, f"is {info.st_size / 2**20:,.0f} MiB; {LIMITS_HINT}")
    return info.st_size
