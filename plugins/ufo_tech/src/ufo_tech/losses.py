"""TeCH's own math: the constrained temporal-distance (TE) objective for φ, the dual loss of its Lagrange
multiplier λ, the goal-progress reward, and the discounted look-ahead window of tracking latents.

The TE objective (TLDR's dual form) pushes the latents of arbitrary state pairs (s, g) apart, through a
saturating −softplus_β(S − d), while each one-step change φ(s') − φ(s) must stay small (||Δφ||² ≤ d in the
reference's sphere geometry, ≤ 1 in TLDR's free one): maximise J = mean_i[−softplus_β(S − d_i)] + λ·mean_i c_i
with λ held fixed, where the slack c_i ≥ 0 means the constraint holds. Then λ follows dual descent on
log λ·mean(c): it grows while the constraint is violated on average and shrinks once it holds. At the optimum
latent distance is a (scaled) temporal distance: in the free geometry, d(s, g) ≤ the number of steps from s to g.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

Geometry = Literal["sphere", "free"]


def latent_distance(a: Tensor, b: Tensor) -> Tensor:
    """sqrt(max(||a − b||², 1e-6)) over the last dim: the clamp keeps the gradient finite at a = b."""
    return (a - b).square().sum(-1).clamp_min(1e-6).sqrt()


def step_slack(phi_x: Tensor, phi_y: Tensor, geometry: Geometry, slack: float = 1.0) -> Tensor:
    """c = min(1 − step², slack) per sample, step² = mean over dims of (φ(y) − φ(x))² for "sphere" (the
    reference: ||Δφ||² ≤ d) or the squared norm ||φ(y) − φ(x)||² for "free" (TLDR's ||Δφ|| ≤ 1)."""
    sq = (phi_y - phi_x).square()
    if geometry == "sphere":
        step = sq.mean(-1)
    elif geometry == "free":
        step = sq.sum(-1)
    else:
        raise ValueError(f"unknown latent geometry '{geometry}': choose sphere or free")
    return (1.0 - step).clamp_max(slack)


def te_objective(phi_x: Tensor, phi_y: Tensor, phi_g: Tensor, lam: Tensor | float, *, scale: float, beta: float,
                 geometry: Geometry, slack: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """phi_x = φ(s), phi_y = φ(s'), phi_g = φ(g) for pseudo-goals g: (N, d) each; λ enters detached.

    Returns (J, c, d): the objective to maximise (the encoder's loss is −J), the per-sample slack c (N,) and
    the per-sample distance d = ||φ(s) − φ(g)|| (N,)."""
    d = latent_distance(phi_x, phi_g)
    c = step_slack(phi_x, phi_y, geometry, slack)
    lam = lam.detach() if isinstance(lam, Tensor) else torch.as_tensor(lam, dtype=phi_x.dtype)
    j = -F.softplus(scale - d, beta=beta).mean() + lam * c.mean()
    return j, c, d


def dual_loss(log_lam: Tensor, slack: Tensor) -> Tensor:
    """log λ · mean(c), c detached: minimising it raises log λ while mean(c) < 0 (violated) and lowers it
    while mean(c) > 0."""
    return log_lam * slack.detach().mean()


def progress_reward(z: Tensor, phi_s: Tensor, phi_next: Tensor) -> Tensor:
    """||z − φ(s)|| − ||z − φ(s')||: how much closer to the goal latent z the transition moved (N,)."""
    return torch.linalg.vector_norm(z - phi_s, dim=-1) - torch.linalg.vector_norm(z - phi_next, dim=-1)


def tracking_weights(horizon: int, discount: float, *, device: torch.device | str | None = None) -> Tensor:
    """w_k ∝ γ_w^k for k = 0 .. H, normalised to Σ w = 1: (H + 1,) in float32."""
    if horizon < 0 or not 0 < discount <= 1:
        raise ValueError(f"tracking window needs H ≥ 0 and 0 < γ_w ≤ 1, got H={horizon}, γ_w={discount}")
    w = torch.pow(torch.tensor(discount, dtype=torch.float64), torch.arange(horizon + 1, dtype=torch.float64))
    return (w / w.sum()).to(device=device, dtype=torch.float32)


def discounted_window(phi: Tensor, weights: Tensor) -> Tensor:
    """z_t = Σ_k w_k φ_{min(t+k, T−1)} along the time dim (−2) of phi (..., T, d): frames past the end repeat
    the last one. Returns (..., T, d), unprojected."""
    h = weights.shape[0] - 1
    padded = torch.cat([phi, phi[..., -1:, :].expand(*phi.shape[:-2], h, phi.shape[-1])], dim=-2)
    windows = padded.unfold(-2, h + 1, 1)  # (..., T, d, H + 1)
    return (windows * weights.to(phi.dtype)).sum(-1)
