"""Gaussian smoothing of velocity tracks along time, shared by the motion library and the deploy source so that
a clip played by `ufo deploy` carries the velocities training saw (numpy and scipy only: deploy imports it)."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

#: σ of the Gaussian that smooths body and root velocities, in source frames (the reference's value)
SMOOTHING_SIGMA_FRAMES = 2.0


def smooth(x: np.ndarray, sigma: float = SMOOTHING_SIGMA_FRAMES) -> np.ndarray:
    """Gaussian smoothing along time (axis 0), edges padded with the end values."""
    if x.shape[0] < 2 or sigma <= 0:
        return x.copy()
    return gaussian_filter1d(x, sigma, axis=0, mode="nearest")
