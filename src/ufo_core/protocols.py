"""The typed contracts between the core and its plugins.

Plugins register implementations of these through the hooks in `ufo_core.registry.hookspecs`. `RobotSpec`
is concrete data (`ufo_core.robot.spec`); the other three are behaviour, so they are protocols here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import torch

    from ufo_core.config import StrictModel
    from ufo_core.motion.clip import RawMotion
    from ufo_core.robot.spec import RobotSpec


@runtime_checkable
class MotionSource(Protocol):
    """Reads one motion file format into raw motions (one per clip in the file).

    `read` must raise `MotionDataError` naming the file (and row/column where it can) for malformed input;
    it never writes anything. The core validates, reorders joints and resamples what it returns.
    """

    name: ClassVar[str]
    suffixes: ClassVar[tuple[str, ...]]

    def read(self, path: Path, robot: RobotSpec, *, fps: float | None = None) -> list[RawMotion]: ...


@runtime_checkable
class Sampler(Protocol):
    """Chooses clips for resets and expert batches.

    Constructed with, per clip, the index of its dataset, and per dataset a fixed mixture weight. `sample`
    returns clip indices; `update_priorities` lets evaluation steer sampling inside a dataset (never across).
    Deterministic for a seed.
    """

    name: ClassVar[str]

    def __init__(self, clip_dataset: Sequence[int], dataset_weights: Sequence[float], *, seed: int) -> None: ...

    def sample(self, n: int) -> np.ndarray: ...

    def update_priorities(self, clip_ids: np.ndarray, priorities: np.ndarray) -> None: ...

    def probabilities(self) -> np.ndarray: ...


@runtime_checkable
class Agent(Protocol):
    """A latent-conditioned learner: acts from observations and a latent z, learns from replay and expert
    batches, and infers z for a task. Its `Config` is a strict pydantic model with named presets."""

    name: ClassVar[str]
    Config: ClassVar[type[StrictModel]]

    def act(self, obs: Mapping[str, torch.Tensor], z: torch.Tensor, *, deterministic: bool = True) -> torch.Tensor: ...

    def update(self, batch: Mapping[str, Any], expert: Mapping[str, Any]) -> dict[str, float]: ...

    def infer_z(self, task: str, data: Any) -> torch.Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
