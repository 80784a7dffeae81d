"""Gaussian smoothing of velocity tracks along time, shared by the motion library and the deploy source so that
a clip played by `ufo deploy` carries the velocities training saw. Numpy only: the deploy runtime runs without
torch, scipy or pydantic on a robot's computer. It computes what the reference's `gaussian_filter1d(...,
mode="nearest")` computes (truncated at 4 σ; tests/test_motion_velocity.py checks it against scipy)."""

from __future__ import annotations

import numpy as np

#: σ of the Gaussian that smooths body and root velocities, in source frames (the reference's value)
SMOOTHING_SIGMA_FRAMES = 2.0
#: the kernel reaches this many σ each side (scipy's default truncation)
TRUNCATE_SIGMAS = 4.0


def gaussian_kernel(sigma: float) -> np.ndarray:
    """Normalised weights at offsets −r … r, r = ⌊4σ + ½⌋."""
    radius = int(TRUNCATE_SIGMAS * sigma + 0.5)
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 * (k / sigma) ** 2)
    return w / w.sum()


def smooth(x: np.ndarray, sigma: float = SMOOTHING_SIGMA_FRAMES) -> np.ndarray:
    """Gaussian smoothing along time (axis 0), edges padded with the end values."""
    if x.shape[0] < 2 or sigma <= 0:
        return x.copy()
    w = gaussian_kernel(sigma)
    r = len(w) // 2
    padded = np.pad(np.asarray(x, dtype=np.float64), [(r, r)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    out = np.zeros(x.shape, dtype=np.float64)
    for i, wi in enumerate(w):
        out += wi * padded[i:i + x.shape[0]]
    return out.astype(np.result_type(x.dtype, np.float32), copy=False)
