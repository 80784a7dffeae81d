"""Sampling for resets and expert batches: a fixed dataset ratio, priorities only within a dataset.

Skill injection (e.g. 95 % LAFAN1, 5 % cartwheels) must keep each dataset's share whatever the priorities do:
merged prioritised sampling across datasets let one dataset crowd out the other and diverged in the paper.
So a draw picks the dataset from the fixed categorical ratio first, then a unit by priority inside it.

The units are whatever the caller numbers: the motion library passes the 10 s windows of its clips
(`ufo_core.motion.windows`), the unit the reference drew and evaluation scores, so a 60 s clip has six
shares to a 10 s clip's one. The constructor's and methods' `clip` names are kept for the plugin protocol.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from ufo_core.errors import UfoError


class SamplerError(UfoError, ValueError):
    """The clips and dataset weights leave nothing to draw, or a saved state does not fit. A UfoError, so a
    command reports it as bad input without a traceback; a ValueError, as it was before, for callers that
    catch that."""


#: what a saved state's priorities are per (states without it are per clip, from before windows)
UNIT = "window-10s"


class FixedRatioSampler:
    name: ClassVar[str] = "fixed-ratio"

    def __init__(self, clip_dataset: Sequence[int], dataset_weights: Sequence[float], *, seed: int) -> None:
        self.clip_dataset = np.asarray(clip_dataset, dtype=int)
        weights = np.asarray(dataset_weights, dtype=float)
        if weights.ndim != 1 or np.any(~np.isfinite(weights)) or np.any(weights < 0):
            raise SamplerError(f"dataset weights must be finite and ≥ 0, got {dataset_weights}")
        if self.clip_dataset.size == 0:
            raise SamplerError("no clips to sample from: the selection of clips is empty (for training: every "
                               "clip is held out by the manifest's `split: test` or `test_clips`)")
        if self.clip_dataset.min() < 0 or self.clip_dataset.max() >= len(weights):
            raise SamplerError("clip_dataset indices must index dataset_weights")
        present = np.bincount(self.clip_dataset, minlength=len(weights)) > 0
        weights = np.where(present, weights, 0.0)  # a dataset without clips cannot be drawn
        if weights.sum() <= 0:
            raise SamplerError("every dataset that has clips has weight 0: give one of them a weight > 0 in the "
                               "manifest")
        self.dataset_weights = weights / weights.sum()
        self.priorities = np.ones(self.clip_dataset.size)
        self._members = [np.flatnonzero(self.clip_dataset == d) for d in range(len(weights))]
        self._rng = np.random.default_rng(seed)

    def sample(self, n: int) -> np.ndarray:
        datasets = self._rng.choice(len(self.dataset_weights), size=n, p=self.dataset_weights)
        out = np.empty(n, dtype=int)
        for d in np.unique(datasets):
            slots = np.flatnonzero(datasets == d)
            members = self._members[d]
            p = self.priorities[members]
            out[slots] = self._rng.choice(members, size=slots.size, p=p / p.sum())
        return out

    def update_priorities(self, clip_ids: np.ndarray, priorities: np.ndarray) -> None:
        priorities = np.asarray(priorities, dtype=float)
        if np.any(~np.isfinite(priorities)) or np.any(priorities <= 0):
            raise ValueError("priorities must be finite and > 0")
        self.priorities[np.asarray(clip_ids, dtype=int)] = priorities

    def state_dict(self) -> dict:
        return {"priorities": self.priorities.copy(), "rng": self._rng.bit_generator.state, "unit": UNIT}

    def load_state_dict(self, state: dict) -> None:
        if state["priorities"].shape != self.priorities.shape:
            if state.get("unit") != UNIT:
                raise SamplerError(f"sampler state has {state['priorities'].size} clip priorities from a ufo that "
                                   f"drew whole clips; this ufo draws 10 s windows ({self.priorities.size} here), "
                                   "so the run cannot resume with it: resume with the ufo that wrote it, or start "
                                   "a new run")
            raise SamplerError(f"sampler state has {state['priorities'].size} window priorities, this library has "
                               f"{self.priorities.size} windows (10 s windows of its clips): resume with the run's "
                               "own data")
        self.priorities = np.asarray(state["priorities"], dtype=float).copy()
        self._rng.bit_generator.state = state["rng"]

    def probabilities(self) -> np.ndarray:
        """Probability of each unit (window) per draw: w_d · π_c / Σ_{c' in d} π_c'."""
        out = np.zeros(self.clip_dataset.size)
        for d, members in enumerate(self._members):
            if members.size:
                p = self.priorities[members]
                out[members] = self.dataset_weights[d] * p / p.sum()
        return out


def priorities_from_errors(errors: np.ndarray, *, low: float = 0.5, high: float = 2.0,
                           scale: float = 2.0) -> np.ndarray:
    """The reference's "exp" rule: π = 2^(scale · clip(error, low, high)), so harder clips are drawn more."""
    return np.power(2.0, scale * np.clip(np.asarray(errors, dtype=float), low, high))
