"""Ensemble critics trained by TD on a per-step reward, and the auxiliary reward they share: the CPR critic
(discriminator reward), the auxiliary "sim-to-real" critic (weighted penalty terms) and TeCH's critics all
use these."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from ufo_core.nn.layers import ResidualEnsemble, pessimistic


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
