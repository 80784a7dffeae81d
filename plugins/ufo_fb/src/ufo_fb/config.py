"""FB agent configuration and its presets.

`paper` is the reference's UFO-FB (FB-CPR with an auxiliary critic) number for number, architecture quirks
included: F and both critics embed (s, z) and (s, a) at depth 6 like their trunks (the reference ignores its
configured embedding depth of 2 there), which makes ≈440 M trainable parameters (F 135.9 M, CPR critic
134.8 M, aux critic 134.8 M, actor 31.9 M, discriminator 2.9 M, B 0.2 M) plus ≈405 M in target copies.
The throughput issue's floor assumes exactly this size.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from ufo_core.nn.config import EncoderConfig, EnsembleConfig, LatentAgentConfig, small_networks


class FBConfig(LatentAgentConfig):
    forward: EnsembleConfig = EnsembleConfig()
    backward: EncoderConfig = EncoderConfig()  # B, onto the sphere of radius √z_dim

    lr_f: float = Field(3e-4, gt=0)
    lr_b: float = Field(1e-5, gt=0)

    fb_target_tau: float = Field(0.01, gt=0, le=1)
    ortho_coef: float = Field(100.0, ge=0)
    fb_pessimism: float = Field(0.0, ge=0)

    reg_coeff: float = Field(0.05, ge=0)  # λ_D of the CPR critic in the actor loss; 0 turns CPR off

    inference_batch_size: int = Field(500_000, ge=1)


#: Each preset is a partial run config: the agent's section and the trainer schedule it was tuned with.
PRESETS: dict[str, dict[str, Any]] = {
    # The reference's numbers (dossier 2.3, 1.4), one GPU with 1024 worlds.
    "paper": {"agent": {}, "env": {"num_envs": 1024},
              "train": {"num_updates": 16, "update_every": 1024, "seed_steps": 10_240,
                        "buffer_size": 5_120_000}},
    # The paper networks and schedule in 24 GB of GPU memory: the replay buffer is the part that does not fit
    # (5.12 M transitions ≈ 25 GB in float32). 2 M transitions in bfloat16 ≈ 5 GB (≈ 39 s of history per
    # world at 1024 worlds, vs 100 s in the paper); the networks, targets and Adam states take ≈ 10 GB.
    "24gb": {"agent": {}, "env": {"num_envs": 1024},
             "train": {"num_updates": 16, "update_every": 1024, "seed_steps": 10_240, "buffer_size": 2_000_000,
                       "buffer_dtype": "bfloat16"}},
    # CPU in minutes: small networks, 16 worlds, short episodes of memory.
    "tiny": {"agent": {**small_networks(256, 2, 128, 256, 2, ensembles=("forward", "critic", "aux_critic"),
                                        encoder="backward"), "z_dim": 32, "batch_size": 256,
                       "rollout_expert_length": 100, "update_z_every_step": 50, "z_buffer_size": 1024,
                       "lr_b": 1e-4, "lr_discriminator": 1e-4, "ortho_coef": 1.0},
             "env": {"num_envs": 16, "threads": 2},
             "train": {"env_steps": 20_000, "seed_steps": 2_048, "update_every": 256, "num_updates": 4,
                       "buffer_size": 20_000, "log_every": 1_024, "checkpoint_every": 10_240,
                       "eval_every": 10_240, "eval_segments": 64, "torch_threads": 1}},
}
