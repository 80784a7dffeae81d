"""Configs of the shared networks, and the builders that turn them into modules for an observation layout.

Algorithms compose these in their own configs (FB: forward map, backward map, actor, critics, discriminator;
TeCH: goal encoder, actor, critics, discriminator). Each network names the observation keys it reads, in order.
Defaults are the reference's paper-scale networks (dossier 2.0).
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping

import torch
from pydantic import Field, model_validator
from torch import Tensor, nn

from ufo_core.config import StrictModel
from ufo_core.nn.discriminator import Discriminator
from ufo_core.nn.layers import LatentEncoder, ResidualActor, ResidualEnsemble

CRITIC_KEYS = ["state", "privileged_state", "last_action", "history_actor"]
ACTOR_KEYS = ["state", "last_action", "history_actor"]  # no privileged information: deployable
ENCODER_KEYS = ["state", "privileged_state"]

#: c_k of the auxiliary reward Σ c_k·aux_k, the reference's weights (aux terms are positive magnitudes).
REFERENCE_AUX_SCALING = {"action_rate": -0.1, "feet_ori": -0.4, "ankle_roll": -4.0, "limits_dof_pos": -10.0,
                         "slippage": -2.0, "undesired_contact": -1.0, "torques": 0.0, "limits_torque": 0.0}


class EnsembleConfig(StrictModel):
    """A residual ensemble (forward map or critic). `embed_depth` is the depth of each input embedding: 6 in
    the reference, whose residual map ignores its configured embedding depth (2) there."""

    hidden: int = Field(2048, ge=2)
    depth: int = Field(6, ge=0)
    embed_depth: int = Field(6, ge=2)
    ensemble: int = Field(2, ge=1)
    keys: list[str] = CRITIC_KEYS


class ActorConfig(StrictModel):
    hidden: int = Field(2048, ge=2)
    depth: int = Field(6, ge=0)
    embed_depth: int = Field(2, ge=2)
    keys: list[str] = ACTOR_KEYS


class EncoderConfig(StrictModel):
    """A latent encoder (FB's backward map B, TeCH's goal encoder φ)."""

    hidden: int = Field(256, ge=1)
    hidden_layers: int = Field(1, ge=1)
    keys: list[str] = ENCODER_KEYS


class DiscriminatorConfig(StrictModel):
    hidden: int = Field(1024, ge=1)
    hidden_layers: int = Field(3, ge=1)
    keys: list[str] = ENCODER_KEYS


def small_networks(hidden: int, depth: int, encoder_hidden: int, discriminator_hidden: int,
                   discriminator_layers: int, *, ensembles: Iterable[str], encoder: str) -> dict:
    """Config overrides that shrink every shared network (for CPU presets); `ensembles` and `encoder` are the
    algorithm's field names for its ensembles and its encoder."""
    ens = {"hidden": hidden, "depth": depth, "embed_depth": 2}
    return {**dict.fromkeys(ensembles, ens), "actor": {"hidden": hidden, "depth": depth, "embed_depth": 2},
            encoder: {"hidden": encoder_hidden},
            "discriminator": {"hidden": discriminator_hidden, "hidden_layers": discriminator_layers}}


def concat(obs: Mapping[str, Tensor], keys: list[str]) -> Tensor:
    """The network input: the listed observation entries, in order."""
    return torch.cat([obs[k] for k in keys], dim=-1)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A target network: a deep copy that takes no gradient (updated by `soft_update`)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


def check_keys(agent: str, keys: Iterable[str], obs_dims: Mapping[str, int]) -> dict[str, int]:
    """The widths of the observation keys an agent's networks read, or an error naming the missing ones."""
    keys = set(keys)
    missing = sorted(keys - set(obs_dims))
    if missing:
        raise ValueError(f"{agent} networks read observation keys {missing}, which the environment does not provide "
                         f"(it has {sorted(obs_dims)}): fix the agent's *.keys settings")
    return {k: obs_dims[k] for k in sorted(keys)}


def _width(keys: list[str], obs_dims: Mapping[str, int]) -> int:
    return sum(obs_dims[k] for k in keys)


def build_ensemble(cfg: EnsembleConfig, obs_dims: Mapping[str, int], z_dim: int, action_dim: int,
                   out_dim: int) -> ResidualEnsemble:
    return ResidualEnsemble(_width(cfg.keys, obs_dims), z_dim, action_dim, out_dim, hidden=cfg.hidden,
                            depth=cfg.depth, embed_depth=cfg.embed_depth, ensemble=cfg.ensemble)


def build_actor(cfg: ActorConfig, obs_dims: Mapping[str, int], z_dim: int, action_dim: int) -> ResidualActor:
    return ResidualActor(_width(cfg.keys, obs_dims), z_dim, action_dim, hidden=cfg.hidden, depth=cfg.depth,
                         embed_depth=cfg.embed_depth)


def build_encoder(cfg: EncoderConfig, obs_dims: Mapping[str, int], z_dim: int, *, norm: bool = True) -> LatentEncoder:
    return LatentEncoder(_width(cfg.keys, obs_dims), z_dim, hidden=cfg.hidden, hidden_layers=cfg.hidden_layers,
                         norm=norm)


def build_discriminator(cfg: DiscriminatorConfig, obs_dims: Mapping[str, int], z_dim: int) -> Discriminator:
    return Discriminator(_width(cfg.keys, obs_dims), z_dim, hidden=cfg.hidden, hidden_layers=cfg.hidden_layers)


class LatentAgentConfig(StrictModel):
    """What every z-conditioned actor-critic agent here shares (FB-CPR, TeCH): its actor, critics and
    discriminator, the batch and discount, the z mixture and relabeling, the rollout latent schedule and the
    auxiliary critic. Defaults are the reference's FB values; an algorithm's config subclasses this and
    re-declares the fields whose reference default differs."""

    z_dim: int = Field(256, ge=2)
    actor: ActorConfig = ActorConfig()
    critic: EnsembleConfig = EnsembleConfig()
    aux_critic: EnsembleConfig = EnsembleConfig()
    discriminator: DiscriminatorConfig = DiscriminatorConfig()
    normalizer_momentum: float = Field(0.01, gt=0, le=1)

    batch_size: int = Field(1024, ge=2)
    discount: float = Field(0.98, gt=0, lt=1)
    lr_actor: float = Field(3e-4, gt=0)
    lr_critic: float = Field(3e-4, gt=0)
    lr_aux_critic: float = Field(3e-4, gt=0)
    lr_discriminator: float = Field(1e-5, gt=0)
    clip_grad_norm: float = Field(0.0, ge=0)  # 0: off
    critic_target_tau: float = Field(0.005, gt=0, le=1)  # critic and aux critic targets
    actor_pessimism: float = Field(0.5, ge=0)
    critic_pessimism: float = Field(0.5, ge=0)
    aux_critic_pessimism: float = Field(0.5, ge=0)
    actor_std: float = Field(0.05, ge=0)  # fixed exploration noise of rollouts and TD targets
    stddev_clip: float = Field(0.3, ge=0)  # noise clip of TD-target and actor-loss actions

    train_goal_ratio: float = Field(0.2, ge=0, le=1)
    expert_asm_ratio: float = Field(0.6, ge=0, le=1)
    relabel_ratio: float = Field(0.8, ge=0, le=1)
    seq_length: int = Field(8, ge=1)  # window of encodings averaged into an expert latent

    use_mix_rollout: bool = True
    update_z_every_step: int = Field(100, ge=1)
    z_buffer_size: int = Field(8192, ge=1)
    rollout_expert_trajectories: bool = True
    rollout_expert_length: int = Field(250, ge=1)
    rollout_expert_fraction: float = Field(0.5, ge=0, le=1)

    grad_penalty: float = Field(10.0, ge=0)  # discriminator gradient penalty
    reg_coeff_aux: float = Field(0.02, ge=0)  # λ_aux of the aux critic in the actor loss; 0 turns it off
    scale_reg: bool = True  # multiply actor regularisers by the mean |Q| of the main objective
    aux_reward_scaling: dict[str, float] = REFERENCE_AUX_SCALING
    aux_reward_tau: float = Field(0.99, gt=0, lt=1)

    @model_validator(mode="after")
    def _windows_and_ratios(self) -> LatentAgentConfig:
        if self.batch_size % self.seq_length:
            raise ValueError(f"batch_size ({self.batch_size}) must be a multiple of seq_length ({self.seq_length}): "
                             "expert batches are whole windows")
        if self.train_goal_ratio + self.expert_asm_ratio > 1:
            raise ValueError("train_goal_ratio + expert_asm_ratio must be ≤ 1 (the rest are random latents)")
        return self
