"""Resample a clip to the control rate: linear interpolation for positions, slerp for the root rotation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip


@dataclass(frozen=True)
class Grid:
    """Where the frames at t = k / fps fall among a clip's own frames: between source frames i0 and i0 + 1,
    at fraction `frac`."""

    i0: np.ndarray
    frac: np.ndarray

    @property
    def i1(self) -> np.ndarray:
        return self.i0 + 1

    def lerp(self, x: np.ndarray) -> np.ndarray:
        """x (T, ...) at the grid's times, interpolated linearly along axis 0."""
        frac = self.frac.reshape(-1, *([1] * (x.ndim - 1)))
        return x[self.i0] + (x[self.i1] - x[self.i0]) * frac


def grid(num_frames: int, src_fps: float, fps: float) -> Grid:
    """Frames at t = k / fps for every k with t ≤ the duration of `num_frames` frames at `src_fps` (≥ 2)."""
    duration = (num_frames - 1) / src_fps
    count = int(np.floor(duration * fps + 1e-9)) + 1
    t = np.arange(count) * (src_fps / fps)  # in source frames
    i0 = np.minimum(np.floor(t).astype(int), num_frames - 2)
    return Grid(i0=i0, frac=t - i0)


def resample(clip: MotionClip, fps: float) -> MotionClip:
    """Frames at t = k / fps for every k with t ≤ the clip's duration."""
    if abs(clip.fps - fps) < 1e-9:
        return clip
    g = grid(clip.num_frames, clip.fps, fps)
    quat = rotations.slerp(clip.root_quat[g.i0], clip.root_quat[g.i1], g.frac)
    return MotionClip(name=clip.name, source=clip.source, fps=float(fps), root_pos=g.lerp(clip.root_pos),
                      root_quat=rotations.make_continuous(quat), joint_pos=g.lerp(clip.joint_pos),
                      synthetic=clip.synthetic)
