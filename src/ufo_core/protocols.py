"""The typed contracts between the core and its plugins.

Plugins register implementations of these through the hooks in `ufo_core.registry.hookspecs`, and the registry
checks each against its contract when the plugin loads (`ufo_core.registry.conformance`): a missing member is
reported on the plugin's record (`ufo plugins`), not discovered deep in a training run. `RobotSpec` is concrete
data (`ufo_core.robot.spec`); the others are behaviour, so they are protocols here. Each lists every member the
core uses, no more: a plugin needs nothing else.

This module sits at the bottom of the import graph (it imports no other part of ufo at run time, only, for
annotations, the types it names, none of which imports it back), so that any layer may depend on it: what an
agent gets from the trainer is described here as the `Replay` and `ExpertWindows` protocols rather than by the
trainer's classes.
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
    from ufo_core.export.modules import ExportModule
    from ufo_core.motion.clip import RawMotion
    from ufo_core.robot.spec import RobotSpec

Obs = Mapping[str, "torch.Tensor"]


@runtime_checkable
class MotionSource(Protocol):
    """Reads one motion file format into raw motions (one per clip in the file). The core validates, reorders
    joints and resamples what it returns; `ufo data import`, training and `ufo deploy` all read through it."""

    #: the format's name, as `--format NAME` and the manifest's `format` take it
    name: ClassVar[str]
    #: lower-case file endings it reads (".csv", ".npz"); a file is offered to the first source whose suffix fits
    suffixes: ClassVar[tuple[str, ...]]

    def read(self, path: Path, robot: RobotSpec, *, fps: float | None = None) -> list[RawMotion]:
        """The clips of `path` for `robot` (joint names as the file spells them; the core matches them to the
        robot's). `fps`: the frame rate when the format does not store one. Raises `MotionDataError` naming the
        file (and row/column where it can) for malformed input; never writes anything."""
        ...


@runtime_checkable
class Sampler(Protocol):
    """Chooses motion for resets and expert batches, in units of the clips' 10 s windows
    (`MotionLibrary.windows`): the parameters keep their `clip` names, but each entry is a window. `env.sampler`
    names the one a run uses. Deterministic for a seed."""

    name: ClassVar[str]
    #: (windows,) each window's priority (> 0). The core reads it to notice that evaluation changed the
    #: priorities (expert windows are then redrawn from `probabilities()`) and, in data-parallel runs, assigns
    #: rank 0's array to every other rank, so a sampler must read it afresh on every draw.
    priorities: np.ndarray

    def __init__(self, clip_dataset: Sequence[int], dataset_weights: Sequence[float], *, seed: int) -> None:
        """`clip_dataset`: per window, the index of its dataset; `dataset_weights`: per dataset, its share of the
        draws (the manifest's weights, not normalised). Raise `ufo_core.motion.sampler.SamplerError` when
        they leave nothing to draw."""
        ...

    def sample(self, n: int) -> np.ndarray:
        """(n,) window indices for n resets."""
        ...

    def update_priorities(self, clip_ids: np.ndarray, priorities: np.ndarray) -> None:
        """Set the priorities (> 0) of windows `clip_ids` from evaluation (harder windows score higher); a sampler
        may use them within a dataset only, or ignore them."""
        ...

    def probabilities(self) -> np.ndarray:
        """(windows,) the probability that one draw of `sample` picks each window (sums to 1): expert windows
        are drawn with it, so that they follow the same distribution as resets."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Priorities and random state, so a resumed run draws what an uninterrupted one would."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()`; raise `SamplerError` when it does not fit these windows."""
        ...


class Replay(Protocol):
    """What an agent may use of the trainer's replay buffer (`ufo_core.train.replay.ReplayBuffer`)."""

    @property
    def capacity(self) -> int:
        """Transitions it holds when full (per rank)."""
        ...

    def __len__(self) -> int:
        """Transitions stored so far."""
        ...

    def sample(
        self,
        n: int,
        *,
        generator: torch.Generator,
        next_keys: tuple[str, ...] = (),
        future_keys: tuple[str, ...] = (),
        future_mean: float = 10.0,
    ) -> dict[str, Any]:
        """n transitions drawn uniformly: "obs/<key>", "action", "aux/<name>", ...; "next/<k>" (the following
        step) for `next_keys`, "future/<k>" (a geometric number of steps later in the episode, mean
        `future_mean`) for `future_keys`, with "future_offset"."""
        ...


class ExpertWindows(Protocol):
    """What an agent may use of the expert motion windows (`ufo_core.train.expert.ExpertMotions`), drawn with the
    environment sampler's probabilities."""

    def windows(self, n: int, length: int) -> dict[str, torch.Tensor]:
        """n runs of `length` consecutive motion frames as observations: each key (n, length, dim)."""
        ...

    def transitions(self, windows: int, seq_length: int, keys: Sequence[str]) -> tuple[Obs, Obs]:
        """(observations, next observations) of `windows` × `seq_length` expert steps, window-major, for the
        `keys` that motion frames have."""
        ...


@dataclass(frozen=True)
class AgentContext:
    """What the trainer tells an agent about the problem when it builds one."""

    obs_dims: dict[str, int]  # observation key -> width, e.g. {"state": 64, "privileged_state": 463, ...}
    action_dim: int
    aux_names: tuple[str, ...]  # auxiliary per-step terms the environment reports (replay keys "aux/<name>")
    device: torch.device
    seed: int
    expert: ExpertWindows | None  # expert windows, when a motion library is loaded
    #: record each update as a CUDA graph (`ufo_core.agents.cuda_graph`); an agent may ignore it
    cuda_graphs: bool = False
    #: the networks' hidden-layer precision (`ufo_core.nn.precision`); None: float32; an agent may ignore it
    compute_dtype: torch.dtype | None = None
    #: compile the networks for the learn step (`ufo_core.nn.precision.compile_networks`); may be ignored
    compile: bool = False
    #: False for an agent that will never `update` (rebuilt from a checkpoint to act, be evaluated or exported):
    #: it may then skip its learning state (optimizers), and `load_state_dict` that part; may be ignored
    learns: bool = True


@runtime_checkable
class Agent(Protocol):
    """A latent-conditioned learner: picks rollout latents, acts from observations and a latent z, learns
    from the replay buffer (and expert windows), and infers z for a prompt (a motion to track, goal states, or a
    reward). `ufo_core.agents.latent_agent.LatentActorCritic` implements the shared parts of an actor-critic
    agent; `examples/ufo-agent-template` is a complete agent written against this protocol only."""

    #: what `ufo train --algo` takes
    name: ClassVar[str]
    #: the agent's strict pydantic config (the run config's `agent` section)
    Config: ClassVar[type[StrictModel]]
    #: names from `update`'s metrics that `ufo train` prints per log row (may be empty)
    headline_metrics: ClassVar[tuple[str, ...]]

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        """Named partial run configs (sections "agent", "train", "env"), such as tiny, 24gb, paper."""
        ...

    @classmethod
    def warmup_phases(cls, cfg: StrictModel) -> dict[str, int]:
        """Phases during which the policy does not learn yet, each lasting until replay holds that many
        transitions per rank (e.g. TeCH's TE-only pretraining); `ufo train` and the Trainer warn when a run is
        shorter. Empty when there are none."""
        ...

    def __init__(self, cfg: StrictModel, ctx: AgentContext) -> None:
        """Build the networks for `ctx`'s observations and actions, on `ctx.device`, seeded by `ctx.seed`."""
        ...

    def rollout_latents(self, obs: Obs, episode_step: torch.Tensor) -> torch.Tensor:
        """(worlds, z_dim) the latent each world acts with at this step (the agent keeps its own schedule);
        called every vector step, also before learning starts."""
        ...

    def act(self, obs: Obs, z: torch.Tensor, *, deterministic: bool = True) -> torch.Tensor:
        """(worlds, action_dim) actions in [−1, 1] (the environment scales them to joint targets), without
        gradients; `deterministic=False` explores (rollouts)."""
        ...

    def update(self, replay: Replay) -> dict[str, torch.Tensor]:
        """One learning round from `replay` (and `ctx.expert`); returns 0-dim tensors, not floats, so that the
        trainer syncs with the device only when it logs."""
        ...

    def infer_tracking(self, obs: Obs) -> torch.Tensor:
        """(T, z_dim) latents for tracking one motion from the observations of its T frames: z_t aims at frame
        t + 1. Raises `ufo_core.errors.UnsupportedTaskError` if the agent cannot track (evaluation then skips
        that suite and says why)."""
        ...

    def infer_goal(self, obs: Obs) -> torch.Tensor:
        """(N, z_dim) one latent per goal state, from the observations of N goal states (rows); what the
        exported encoder computes. Raises `UnsupportedTaskError` if the agent has no goal latents."""
        ...

    def infer_reward(self, obs: Obs, rewards: torch.Tensor) -> torch.Tensor:
        """(z_dim,) one latent for a reward, from the observations of N sampled states and their rewards (N,).
        Raises `UnsupportedTaskError` if the agent has no reward prompting (e.g. TeCH)."""
        ...

    def export_modules(self) -> dict[str, ExportModule]:
        """The deployable networks, as independent CPU modules that `ufo export` writes to ONNX: "policy" (the
        actor's observation keys, then "z" → "action", the deterministic `act` with the normalizer inside) and,
        if the agent has one, "encoder" (a state's observation keys → "z", as `infer_goal`). Raises
        `UnsupportedTaskError` for an agent that cannot be exported (`ufo export` says so)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs (networks, optimizers, random streams, latent state): nested
        dicts/lists of tensors, arrays, numbers, strings and None (`ufo_core.train.state_io`). An agent built
        with `AgentContext.learns` false may leave out what only learning needs."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()`, which is loaded back on the CPU."""
        ...
