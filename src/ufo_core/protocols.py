"""The typed contracts between the core and its plugins.

Plugins register implementations of these through the hooks in `ufo_core.registry.hookspecs`. `RobotSpec`
is concrete data (`ufo_core.robot.spec`); the other three are behaviour, so they are protocols here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import torch

    from ufo_core.config import StrictModel
    from ufo_core.motion.clip import RawMotion
    from ufo_core.robot.spec import RobotSpec
    from ufo_core.train.expert import ExpertMotions
    from ufo_core.train.replay import ReplayBuffer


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
    """Chooses motion for resets and expert batches, in units of the clips' 10 s windows
    (`MotionLibrary.windows`): the parameters keep their `clip` names, but each entry is a window.

    Constructed with, per window, the index of its dataset, and per dataset a fixed mixture weight. `sample`
    returns window indices; `update_priorities` lets evaluation steer sampling inside a dataset (never
    across). Deterministic for a seed.
    """

    name: ClassVar[str]

    def __init__(self, clip_dataset: Sequence[int], dataset_weights: Sequence[float], *, seed: int) -> None: ...

    def sample(self, n: int) -> np.ndarray: ...

    def update_priorities(self, clip_ids: np.ndarray, priorities: np.ndarray) -> None: ...

    def probabilities(self) -> np.ndarray: ...

    def state_dict(self) -> dict[str, Any]:
        """Priorities and random state, so a resumed run draws what an uninterrupted one would."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class AgentContext:
    """What the trainer tells an agent about the problem when it builds one."""

    obs_dims: dict[str, int]  # observation key -> width, e.g. {"state": 64, "privileged_state": 463, ...}
    action_dim: int
    aux_names: tuple[str, ...]  # auxiliary per-step terms the environment reports (replay keys "aux/<name>")
    device: torch.device
    seed: int
    expert: ExpertMotions | None  # expert windows, when a motion library is loaded
    #: record each update as a CUDA graph (`ufo_core.agents.cuda_graph`); an agent may ignore it
    cuda_graphs: bool = False
    #: the networks' hidden-layer precision (`ufo_core.nn.precision`); None: float32; an agent may ignore it
    compute_dtype: torch.dtype | None = None
    #: compile the networks for the learn step (`ufo_core.nn.precision.compile_networks`); may be ignored
    compile: bool = False


@runtime_checkable
class Agent(Protocol):
    """A latent-conditioned learner: picks rollout latents, acts from observations and a latent z, learns
    from the replay buffer (and expert windows), and infers z for a task. Its `Config` is a strict pydantic
    model; `presets()` names partial run configs (sections "agent", "train", "env") such as tiny, 24gb, paper.

    `act` returns actions in [−1, 1] (the environment scales them to joint targets), without gradients.
    `update` returns 0-dim tensors, not floats, so that the trainer syncs with the device only when it logs.
    `infer_z(task, data)`: "goal": data = observations of goal states (rows) → one z per row; "tracking":
    data = observations of one motion's T frames → (T, d), z_t aims at frame t + 1; "reward": data =
    (observations, rewards (N,)) of sampled states → one z. A task the agent has no latent for raises
    `ufo_core.errors.UnsupportedTaskError` (evaluation then skips that suite and says why).
    `state_dict` holds everything a resumed run needs (networks, optimizers, random streams, latent state):
    nested dicts/lists of tensors, arrays, numbers, strings and None (`ufo_core.train.state_io`); it is loaded
    back on the CPU. Optional: a class attribute `headline_metrics` (names from `update`) that `ufo train`
    prints per log row; a classmethod `warmup_phases(cfg) -> dict[str, int]` naming phases during which the
    policy does not learn yet, each lasting until replay holds that many transitions (per rank; e.g. TeCH's
    TE-only pretraining), which `ufo train` and the Trainer warn about when a run is shorter; and a method
    `export_modules() -> dict[str, ufo_core.export.modules.ExportModule]`
    that `ufo export` writes to ONNX: "policy" (the actor's observation keys, then "z" → "action", the
    deterministic `act` with the normalizer inside) and, if the agent has one, "encoder" (a state's observation
    keys → "z", as `infer_z("goal")`); without it `ufo export` says the agent cannot be exported.
    `ufo_core.agents.latent_agent.LatentActorCritic` implements the shared parts of an actor-critic agent;
    `examples/ufo-agent-template` is a complete agent written against this protocol only."""

    name: ClassVar[str]
    Config: ClassVar[type[StrictModel]]

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]: ...

    def __init__(self, cfg: StrictModel, ctx: AgentContext) -> None: ...

    def rollout_latents(self, obs: Mapping[str, torch.Tensor], episode_step: torch.Tensor) -> torch.Tensor:
        """The latent each world acts with at this step (the agent keeps its own schedule)."""
        ...

    def act(self, obs: Mapping[str, torch.Tensor], z: torch.Tensor, *, deterministic: bool = True) -> torch.Tensor: ...

    def update(self, replay: ReplayBuffer) -> dict[str, torch.Tensor]: ...

    def infer_z(self, task: str, data: Any) -> torch.Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
