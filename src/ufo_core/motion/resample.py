"""Resample a clip to the control rate: linear interpolation for positions, slerp for the root rotation."""

from __future__ import annotations

import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip


def resample(clip: MotionClip, fps: float) -> MotionClip:
    """Frames at t = k / fps for every k with t ≤ the clip's duration."""
    if abs(clip.fps - fps) < 1e-9:
        return clip
    count = int(np.floor(clip.duration * fps + 1e-9)) + 1
    t = np.arange(count) * (clip.fps / fps)  # in source frames
    i0 = np.minimum(np.floor(t).astype(int), clip.num_frames - 2)
    frac = t - i0
    i1 = i0 + 1

    def lerp(x: np.ndarray) -> np.ndarray:
        return x[i0] + (x[i1] - x[i0]) * frac[:, None]

    quat = rotations.slerp(clip.root_quat[i0], clip.root_quat[i1], frac)
    return MotionClip(name=clip.name, source=clip.source, fps=float(fps), root_pos=lerp(clip.root_pos),
                      root_quat=rotations.make_continuous(quat), joint_pos=lerp(clip.joint_pos),
                      synthetic=clip.synthetic)
