"""FB agent configuration and its presets.

`paper` is the reference's UFO-FB (FB-CPR with an auxiliary critic) number for number, architecture quirks
included: F and both critics embed (s, z) and (s, a) at depth 6 like their trunks (the reference ignores its
configured embedding depth of 2 there), which makes ≈440 M trainable parameters (F 135.9 M, CPR critic
134.8 M, aux critic 134.8 M, actor 31.9 M, discriminator 2.9 M, B 0.2 M) plus ≈405 M in target copies.
The throughput issue's floor assumes exactly this size.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, model_validator

from ufo_core.config import StrictModel
from ufo_core.nn.config import (
    REFERENCE_AUX_SCALING,
    ActorConfig,
    DiscriminatorConfig,
    EncoderConfig,
    EnsembleConfig,
    small_networks,
)


class FBConfig(StrictModel):
    z_dim: int = Field(256, ge=2)
    forward: EnsembleConfig = EnsembleConfig()
    backward: EncoderConfig = EncoderConfig()  # B, onto the sphere of radius √z_dim
    actor: ActorConfig = ActorConfig()
    critic: EnsembleConfig = EnsembleConfig()
    aux_critic: EnsembleConfig = EnsembleConfig()
    discriminator: DiscriminatorConfig = DiscriminatorConfig()
    normalizer_momentum: float = Field(0.01, gt=0, le=1)

    batch_size: int = Field(1024, ge=2)
    discount: float = Field(0.98, gt=0, lt=1)
    lr_f: float = Field(3e-4, gt=0)
    lr_b: float = Field(1e-5, gt=0)
    lr_actor: float = Field(3e-4, gt=0)
    lr_critic: float = Field(3e-4, gt=0)
    lr_aux_critic: float = Field(3e-4, gt=0)
    lr_discriminator: float = Field(1e-5, gt=0)
    clip_grad_norm: float = Field(0.0, ge=0)  # 0: off

    fb_target_tau: float = Field(0.01, gt=0, le=1)
    critic_target_tau: float = Field(0.005, gt=0, le=1)
    ortho_coef: float = Field(100.0, ge=0)
    fb_pessimism: float = Field(0.0, ge=0)
    actor_pessimism: float = Field(0.5, ge=0)
    critic_pessimism: float = Field(0.5, ge=0)
    aux_critic_pessimism: float = Field(0.5, ge=0)
    actor_std: float = Field(0.05, ge=0)
    stddev_clip: float = Field(0.3, ge=0)

    train_goal_ratio: float = Field(0.2, ge=0, le=1)
    expert_asm_ratio: float = Field(0.6, ge=0, le=1)
    relabel_ratio: float = Field(0.8, ge=0, le=1)
    seq_length: int = Field(8, ge=1)  # window of B encodings averaged into an expert / tracking latent

    use_mix_rollout: bool = True
    update_z_every_step: int = Field(100, ge=1)
    z_buffer_size: int = Field(8192, ge=1)
    rollout_expert_trajectories: bool = True
    rollout_expert_length: int = Field(250, ge=1)
    rollout_expert_fraction: float = Field(0.5, ge=0, le=1)

    reg_coeff: float = Field(0.05, ge=0)  # λ_D of the CPR critic in the actor loss; 0 turns CPR off
    scale_reg: bool = True
    grad_penalty: float = Field(10.0, ge=0)
    reg_coeff_aux: float = Field(0.02, ge=0)  # λ_aux; 0 turns the auxiliary critic off
    aux_reward_scaling: dict[str, float] = REFERENCE_AUX_SCALING
    aux_reward_tau: float = Field(0.99, gt=0, lt=1)

    inference_batch_size: int = Field(500_000, ge=1)

    @model_validator(mode="after")
    def _windows(self) -> FBConfig:
        if self.batch_size % self.seq_length:
            raise ValueError(f"batch_size ({self.batch_size}) must be a multiple of seq_length ({self.seq_length}): "
                             "expert batches are whole windows")
        if self.train_goal_ratio + self.expert_asm_ratio > 1:
            raise ValueError("train_goal_ratio + expert_asm_ratio must be ≤ 1 (the rest are random latents)")
        return self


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
                       "buffer_size": 20_000, "log_every": 1_024, "checkpoint_every": 10_240}},
}
