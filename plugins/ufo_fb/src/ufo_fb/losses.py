"""The two losses that make F·B a successor measure.

With M_ij = F(s_i, a_i, z_i)·B(s'_j), the measure loss is the TD residual Δ = M − γ·M̄ (M̄ from the target
networks at the next state and action) measured against the data distribution: its off-diagonal pairs
estimate ∫Δ² under the state marginal, and its diagonal rewards reaching the sampled next state. The
orthonormality loss keeps E[B Bᵀ] close to the identity so that B is a usable basis of rewards.
"""

from __future__ import annotations

import torch
from torch import Tensor


def _off_diagonal_mean_square(x: Tensor) -> Tensor:
    """Σ_{i≠j} x_ij² / (N(N−1)) for the last two dims (N × N), summed over any leading dims."""
    n = x.shape[-1]
    off = x.square().sum((-2, -1)) - torch.diagonal(x, dim1=-2, dim2=-1).square().sum(-1)
    return (off / (n * (n - 1))).sum()


def fb_measure_loss(m: Tensor, target_m: Tensor, discount: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """m: (n, N, N) per ensemble member; target_m: (N, N); discount: (N,) γ·(1 − terminated).

    Returns (loss, off-diagonal part, diagonal part): L = ½ Σ_k Σ_{i≠j} Δ²/(N(N−1)) − Σ_k mean_i Δ_ii."""
    delta = m - discount[:, None] * target_m
    off = 0.5 * _off_diagonal_mean_square(delta)
    diag = torch.diagonal(delta, dim1=-2, dim2=-1).mean(-1).sum()
    return off - diag, off.detach(), diag.detach()


def orthonormality_loss(b: Tensor) -> Tensor:
    """b: (N, d). L = ½ Σ_{i≠j} C_ij²/(N(N−1)) − mean_i C_ii with C = B Bᵀ (constant diagonal when B is on
    the sphere, so then only the off-diagonal term trains)."""
    c = b @ b.T
    return 0.5 * _off_diagonal_mean_square(c) - torch.diagonal(c).mean()
