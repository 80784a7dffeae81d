"""Ensemble critics trained by TD on a per-step reward, and the auxiliary reward they share: the CPR critic
(discriminator reward), the auxiliary "sim-to-real" critic (weighted penalty terms) and TeCH's critics all
use these."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from ufo_core.nn.config import EnsembleConfig, build_ensemble, concat, frozen_copy
from ufo_core.nn.layers import ResidualEnsemble, pessimistic, soft_update
from ufo_core.nn.normalizers import RewardScaler


def critic_td_loss(critic: ResidualEnsemble, target: ResidualEnsemble, *, obs: Tensor, action: Tensor, z: Tensor,
                   next_obs: Tensor, next_action: Tensor, reward: Tensor, discount: Tensor,
                   pessimism: float) -> tuple[Tensor, Tensor]:
    """(loss, mean Q) for Q(s, a, z) ← r + γ·pess(Q̄(s', a', z)); the loss is ½·n·MSE over the n members,
    i.e. the sum of each member's ½·MSE, so each member learns at the rate of a single critic."""
    with torch.no_grad():
        next_q = pessimistic(target(next_obs, z, next_action)[..., 0], pessimism)
        y = reward + discount * next_q
    q = critic(obs, z, action)[..., 0]
    loss = 0.5 * q.shape[0] * ((q - y) ** 2).mean()
    return loss, q.detach().mean()


def weighted_aux_reward(aux: Mapping[str, Tensor], scaling: Mapping[str, float]) -> Tensor:
    """Σ_k c_k·aux_k over the terms with a non-zero weight (penalty terms are magnitudes, so c_k < 0)."""
    terms = [c * aux[k] for k, c in scaling.items() if c != 0.0]
    if not terms:
        raise ValueError("auxiliary reward scaling has no non-zero weight")
    return torch.stack(terms).sum(0)


class Critic(nn.Module):
    """An ensemble Q(s, a, z) with its target network, reading the observation keys of its config."""

    def __init__(self, cfg: EnsembleConfig, obs_dims: Mapping[str, int], z_dim: int, action_dim: int):
        super().__init__()
        self.keys = list(cfg.keys)
        self.online = build_ensemble(cfg, obs_dims, z_dim, action_dim, 1)
        self.target = frozen_copy(self.online)

    def loss(self, *, obs: Mapping[str, Tensor], action: Tensor, z: Tensor, next_obs: Mapping[str, Tensor],
             next_action: Tensor, reward: Tensor, discount: Tensor, pessimism: float) -> tuple[Tensor, Tensor]:
        return critic_td_loss(self.online, self.target, obs=concat(obs, self.keys), action=action, z=z,
                              next_obs=concat(next_obs, self.keys), next_action=next_action, reward=reward,
                              discount=discount, pessimism=pessimism)

    def value(self, obs: Mapping[str, Tensor], z: Tensor, action: Tensor, pessimism: float) -> Tensor:
        """The pessimistic ensemble value (B,), differentiable in the action (for the actor)."""
        return pessimistic(self.online(concat(obs, self.keys), z, action)[..., 0], pessimism)

    def update_target(self, tau: float) -> None:
        soft_update(self.target, self.online, tau)


class AuxiliaryCritic(Critic):
    """The "sim-to-real" critic: its reward is the weighted sum of the environment's auxiliary penalty terms,
    scaled (never shifted) by an EMA estimate of its spread so that the actor's weight on it does not depend on
    the penalties' units."""

    def __init__(self, cfg: EnsembleConfig, obs_dims: Mapping[str, int], z_dim: int, action_dim: int, *,
                 scaling: Mapping[str, float], reward_tau: float):
        super().__init__(cfg, obs_dims, z_dim, action_dim)
        self.scaling = dict(scaling)
        self.scaler = RewardScaler(reward_tau)

    def reward(self, batch: Mapping[str, Tensor]) -> Tensor:
        """From a replay batch's "aux/<term>" entries; updates the scale statistics."""
        return self.scaler(weighted_aux_reward({k[4:]: v for k, v in batch.items() if k.startswith("aux/")},
                                               self.scaling))


def check_aux_scaling(scaling: Mapping[str, float], aux_names: tuple[str, ...]) -> None:
    unknown = sorted(set(scaling) - set(aux_names))
    if unknown:
        raise ValueError(f"agent.aux_reward_scaling names {unknown}, which the environment does not report "
                         f"(it has {list(aux_names)})")
