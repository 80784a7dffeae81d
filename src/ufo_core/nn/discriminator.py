"""Style discriminator D(s, z) and its WGAN-GP-regularised logistic loss.

It tells expert (motion-capture) state/latent pairs from ones the policy visits; its logit is the
style reward that pulls the policy towards human-like motion.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ufo_core.nn.layers import AlignedLinear, initialise
from ufo_core.nn.precision import MixedPrecisionNetwork, widen


class Discriminator(MixedPrecisionNetwork):
    """MLP on concat[z, obs] -> one logit per sample, shape (B, 1)."""

    compilable = False  # the gradient penalty differentiates its input gradient (no double backward compiled)

    def __init__(self, obs_dim: int, z_dim: int, *, hidden: int, hidden_layers: int) -> None:
        super().__init__()
        if hidden_layers < 1:
            raise ValueError(f"Discriminator needs hidden_layers >= 1, got {hidden_layers}")
        layers: list[nn.Module] = [AlignedLinear(z_dim + obs_dim, hidden), nn.LayerNorm(hidden), nn.Tanh()]
        for _ in range(hidden_layers - 1):
            layers += [AlignedLinear(hidden, hidden), nn.ReLU()]
        layers.append(AlignedLinear(hidden, 1))
        self.net = nn.Sequential(*layers)
        initialise(self)

    def compute(self, obs: Tensor, z: Tensor) -> Tensor:
        *hidden, head = self.net
        x = torch.cat([z, obs], dim=-1)
        with self.hidden_precision(x):
            for layer in hidden:
                x = layer(x)
        with self.output_precision(x):
            return head(widen(x))

    def reward(self, obs: Tensor, z: Tensor) -> Tensor:
        """log D - log(1 - D): the logit, but bounded (|r| <= ~16.1) by clamping D to [1e-7, 1 - 1e-7]."""
        d = torch.sigmoid(self(obs, z)).clamp(1e-7, 1.0 - 1e-7)
        return torch.log(d) - torch.log1p(-d)


def gradient_penalty(
    disc: Discriminator,
    expert_obs: Tensor,
    expert_z: Tensor,
    train_obs: Tensor,
    train_z: Tensor,
    generator: torch.Generator | None = None,
) -> Tensor:
    """mean((||grad D(x_hat)||_2 - 1)^2) on random interpolates of expert and policy samples (WGAN-GP).

    One alpha per sample mixes obs and z alike; the graph is kept so the penalty trains the discriminator.
    """
    alpha = torch.rand(expert_obs.shape[0], 1, generator=generator, device=expert_obs.device, dtype=expert_obs.dtype)
    obs_hat = (alpha * expert_obs + (1 - alpha) * train_obs).detach().requires_grad_(True)
    z_hat = (alpha * expert_z + (1 - alpha) * train_z).detach().requires_grad_(True)
    logit = disc(obs_hat, z_hat)
    grads = torch.autograd.grad(logit.sum(), (obs_hat, z_hat), create_graph=True)
    grad_norm = torch.cat(grads, dim=-1).norm(2, dim=-1)
    return ((grad_norm - 1) ** 2).mean()


def discriminator_loss(
    disc: Discriminator,
    expert_obs: Tensor,
    expert_z: Tensor,
    train_obs: Tensor,
    train_z: Tensor,
    *,
    gp_coef: float,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Binary cross-entropy (expert = 1, policy = 0) on logits plus ``gp_coef`` times the gradient penalty."""
    expert_logit = disc(expert_obs, expert_z)
    train_logit = disc(train_obs, train_z)
    gp = gradient_penalty(disc, expert_obs, expert_z, train_obs, train_z, generator=generator)
    loss = -F.logsigmoid(expert_logit).mean() + F.softplus(train_logit).mean() + gp_coef * gp
    metrics = {
        "disc_loss": loss.detach(),
        "disc_expert_logit": expert_logit.mean().detach(),
        "disc_train_logit": train_logit.mean().detach(),
        "disc_gp": gp.detach(),
    }
    return loss, metrics
