"""10 s windows of clips: what resets and expert batches draw, and what in-training evaluation scores.

The reference cut every motion into windows of round(10·fps) frames with a stride of 10 s, keeping a tail of
at least 1 s (`clip.py`), and then treated each window as a motion of its own: the sampler drew a window
(by priority inside its dataset) and a start time uniformly inside it, and evaluation scored windows. A long
clip therefore gets one share per 10 s of motion. ufo keeps whole clips in the library (velocities at a
window's seam come from the continuous motion, not from a one-sided difference at a cut) and cuts the same
windows over the clip's frames (at the control rate) when it samples. The one difference: a clip shorter than
the 1 s minimum is one window here; the reference dropped it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: window length and stride, seconds (the reference's clip_seconds = stride_seconds = 10)
WINDOW_S = 10.0
#: the shortest tail kept as a window of its own, seconds (the reference's min_clip_seconds)
MIN_TAIL_S = 1.0


class _Clip(Protocol):
    @property
    def num_frames(self) -> int: ...

    @property
    def fps(self) -> float: ...


class _HasClip(Protocol):
    @property
    def clip(self) -> _Clip: ...


@dataclass(frozen=True)
class Windows:
    """Window w covers frames [start[w], start[w] + length[w]) of clip clip[w] (an index into the clip list
    the windows were cut from). Windows are ordered by clip, then start."""

    clip: np.ndarray  # (W,) int
    start: np.ndarray  # (W,) int
    length: np.ndarray  # (W,) int

    def __len__(self) -> int:
        return int(self.clip.size)

    def index(self) -> dict[tuple[int, int], int]:
        """(clip, start frame) → window id."""
        return {(int(c), int(s)): w for w, (c, s) in enumerate(zip(self.clip, self.start, strict=True))}


def cut_windows(num_frames: Sequence[int], fps: Sequence[float], *, window_s: float = WINDOW_S,
                min_tail_s: float = MIN_TAIL_S) -> Windows:
    """Windows of round(window_s·fps) frames, stride the same, per clip; the tail becomes a window when it
    has at least round(min_tail_s·fps) frames, and a clip shorter than a window is one window."""
    clip, start, length = [], [], []
    for c, (n, rate) in enumerate(zip(num_frames, fps, strict=True)):
        size = max(1, round(window_s * rate))
        tail_min = max(1, round(min_tail_s * rate))
        for s in range(0, max(int(n), 1), size):
            count = min(size, int(n) - s)
            if count == size or s == 0 or count >= tail_min:
                clip.append(c)
                start.append(s)
                length.append(max(count, 1))
    as_int = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return Windows(clip=as_int(clip), start=as_int(start), length=as_int(length))


def clip_windows(clips: Sequence[_HasClip]) -> Windows:
    """The windows of library clips (anything with `.clip.num_frames` and `.clip.fps`), at their own rate."""
    return cut_windows([c.clip.num_frames for c in clips], [c.clip.fps for c in clips])
