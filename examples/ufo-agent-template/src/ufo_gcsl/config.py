"""GCSL's config (a strict pydantic model: an unknown or mistyped key is an error naming `agent.<field>`) and
its presets (partial run configs with "agent", "train" and "env" sections, see docs/training.md)."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from ufo_core.config import StrictModel
from ufo_core.nn import ActorConfig, EncoderConfig


class GCSLConfig(StrictModel):
    z_dim: int = Field(64, ge=2)  # latents lie on the sphere of radius √z_dim, like FB's and TeCH's
    # goal encoder: future observation → z; reads privileged keys, which only inference needs, never the robot
    encoder: EncoderConfig = EncoderConfig(hidden=256)
    # π(s, z): reads no privileged keys, so it is deployable
    actor: ActorConfig = ActorConfig(hidden=1024, depth=4)
    normalizer_momentum: float = Field(0.01, gt=0, le=1)

    batch_size: int = Field(1024, ge=2)
    lr_actor: float = Field(3e-4, gt=0)
    lr_encoder: float = Field(3e-4, gt=0)
    future_mean: float = Field(20.0, ge=1)  # mean of the geometric offset k of the hindsight goal s_{t+k}

    actor_std: float = Field(0.1, ge=0)  # Gaussian exploration noise of rollout actions
    update_z_every_step: int = Field(50, ge=1)  # a world redraws its latent every this many episode steps
    z_buffer_size: int = Field(8192, ge=1)  # recent training latents that rollouts draw from


PRESETS: dict[str, dict[str, Any]] = {
    # `ufo train` picks "paper" when no --preset is given on a CUDA machine, so a GPU-sized preset has that
    # name; there is no published GCSL humanoid setting. FB's single-GPU schedule and replay.
    "paper": {"agent": {}, "env": {"num_envs": 1024},
              "train": {"num_updates": 16, "update_every": 1024, "seed_steps": 10_240, "buffer_size": 5_120_000}},
    # CPU in minutes (the default without CUDA): small networks, 16 worlds, 20k transitions.
    "tiny": {"agent": {"z_dim": 32, "encoder": {"hidden": 128}, "actor": {"hidden": 256, "depth": 2},
                       "batch_size": 256, "lr_actor": 1e-3, "lr_encoder": 1e-3, "future_mean": 10.0,
                       "z_buffer_size": 1024},
             "env": {"num_envs": 16, "threads": 2},
             "train": {"env_steps": 20_000, "seed_steps": 2_048, "update_every": 256, "num_updates": 4,
                       "buffer_size": 20_000, "log_every": 1_024, "checkpoint_every": 10_240}},
}
