"""Configs of the shared networks, and the builders that turn them into modules for an observation layout.

Algorithms compose these in their own configs (FB: forward map, backward map, actor, critics, discriminator;
TeCH: goal encoder, actor, critics, discriminator). Each network names the observation keys it reads, in order.
Defaults are the reference's paper-scale networks (dossier 2.0).
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping

import torch
from pydantic import Field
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
