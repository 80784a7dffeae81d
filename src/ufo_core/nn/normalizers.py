"""Running normalizers for observations and rewards, kept as modules so their statistics are checkpointed."""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ObsNormalizer(nn.Module):
    """Per-key running mean/variance normalisation of a dict observation.

    Statistics change only through :meth:`update`, so normalising (``forward``) is a fixed map whatever the
    module's train/eval flag: a learner can normalise target and online batches identically.
    """

    def __init__(self, dims: dict[str, int], momentum: float = 0.01) -> None:
        super().__init__()
        self.norms = nn.ModuleDict({k: nn.BatchNorm1d(d, affine=False, momentum=momentum) for k, d in dims.items()})

    @torch.no_grad()
    def update(self, obs: Mapping[str, Tensor]) -> None:
        """Fold a raw batch (any leading dims) into the running statistics; unknown keys are ignored."""
        for key, bn in self.norms.items():
            if key not in obs:
                continue
            x = obs[key]
            was_training = bn.training
            bn.train(True)
            bn(x.reshape(-1, x.shape[-1]))
            bn.train(was_training)

    def forward(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        for key, x in obs.items():
            if key not in self.norms:
                out[key] = x
                continue
            bn = self.norms[key]
            flat = F.batch_norm(x.reshape(-1, x.shape[-1]), bn.running_mean, bn.running_var, training=False,
                                eps=bn.eps)
            out[key] = flat.reshape(x.shape)
        return out


class RewardScaler(nn.Module):
    """Divide rewards by a bias-corrected EMA estimate of their standard deviation.

    Scale only, never re-centred: shifting a reward would change the relative value of surviving versus
    terminating, and would flip the sign of rewards the agent should seek or avoid.
    """

    mean: Tensor
    mean_sq: Tensor
    count: Tensor

    def __init__(self, tau: float = 0.99, eps: float = 1e-8) -> None:
        super().__init__()
        self.tau, self.eps = tau, eps
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def forward(self, r: Tensor) -> Tensor:
        """Update the statistics with this batch (training mode only), then scale it."""
        if self.training:
            with torch.no_grad():
                r64 = r.detach().double()
                self.mean.mul_(self.tau).add_((1 - self.tau) * r64.mean())
                self.mean_sq.mul_(self.tau).add_((1 - self.tau) * r64.square().mean())
                self.count.add_(1)
        correction = 1 - torch.pow(self.tau, self.count)
        var = self.mean_sq / correction - (self.mean / correction) ** 2
        # before any update the correction is 0 and var is NaN: leave rewards unscaled (no host sync needed)
        scale = torch.where(self.count > 0, var.clamp_min(self.eps).rsqrt(), torch.ones_like(var))
        return r * scale.to(r.dtype)
