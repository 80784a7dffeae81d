"""The FB measure loss and the orthonormality loss against element-by-element double loops in float64, their
gradients against autograd of those loops and against the closed form, and the sphere case of the
orthonormality loss (constant diagonal term −d)."""

from __future__ import annotations

import math

import pytest
import torch
from ufo_fb.losses import fb_measure_loss, orthonormality_loss

from ufo_core.nn.layers import project_z


def _slow_fb(m: torch.Tensor, target_m: torch.Tensor, discount: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """½ Σ_k Σ_{i≠j} Δ^k_ij² / (N(N−1)) and Σ_k mean_i Δ^k_ii, one element at a time."""
    n_members, big_n, _ = m.shape
    off = torch.zeros((), dtype=torch.float64)
    diag = torch.zeros((), dtype=torch.float64)
    for k in range(n_members):
        for i in range(big_n):
            for j in range(big_n):
                delta = m[k, i, j] - discount[i] * target_m[i, j]
                if i == j:
                    diag = diag + delta / big_n
                else:
                    off = off + 0.5 * delta * delta / (big_n * (big_n - 1))
    return off - diag, off, diag


def _slow_ortho(b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(loss, ½ off-diagonal part, mean diagonal) with C_ij = Σ_d b_id b_jd computed by hand."""
    big_n, dim = b.shape
    off = torch.zeros((), dtype=torch.float64)
    diag = torch.zeros((), dtype=torch.float64)
    for i in range(big_n):
        for j in range(big_n):
            c = sum(b[i, d] * b[j, d] for d in range(dim))
            if i == j:
                diag = diag + c / big_n
            else:
                off = off + 0.5 * c * c / (big_n * (big_n - 1))
    return off - diag, off, diag


def _inputs(n: int, big_n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    m = torch.randn(n, big_n, big_n, generator=g, dtype=torch.float64)
    target_m = torch.randn(big_n, big_n, generator=g, dtype=torch.float64)
    # γ·(1 − terminated): some rows terminated (0), the rest a discount.
    discount = 0.98 * (torch.rand(big_n, generator=g, dtype=torch.float64) > 0.3).double()
    return m, target_m, discount


@pytest.mark.parametrize(("n", "big_n", "seed"), [(1, 2, 0), (1, 5, 1), (2, 4, 2), (3, 7, 3), (2, 9, 4)])
def test_fb_measure_loss_matches_double_loop(n: int, big_n: int, seed: int) -> None:
    m, target_m, discount = _inputs(n, big_n, seed)
    loss, off, diag = fb_measure_loss(m, target_m, discount)
    slow_loss, slow_off, slow_diag = _slow_fb(m, target_m, discount)
    torch.testing.assert_close(loss, slow_loss, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(off, slow_off, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(diag, slow_diag, rtol=1e-12, atol=1e-12)
    assert loss.shape == off.shape == diag.shape == ()


def test_fb_measure_loss_exact_small_case() -> None:
    """N = 2, one member, hand-computed: Δ = [[1, 2], [3, 4]] − [[0.5·2, 0.5·2], [0, 0]] = [[0, 1], [3, 4]];
    off = ½ (1² + 3²) / 2 = 2.5, diag = (0 + 4) / 2 = 2, loss = 0.5."""
    m = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]], dtype=torch.float64)
    target_m = torch.full((2, 2), 2.0, dtype=torch.float64)
    discount = torch.tensor([0.5, 0.0], dtype=torch.float64)
    loss, off, diag = fb_measure_loss(m, target_m, discount)
    assert off.item() == pytest.approx(2.5, abs=1e-15)
    assert diag.item() == pytest.approx(2.0, abs=1e-15)
    assert loss.item() == pytest.approx(0.5, abs=1e-15)


@pytest.mark.parametrize(("n", "big_n", "seed"), [(1, 3, 10), (2, 5, 11), (3, 6, 12)])
def test_fb_measure_loss_gradient(n: int, big_n: int, seed: int) -> None:
    m, target_m, discount = _inputs(n, big_n, seed)
    m_fast = m.clone().requires_grad_(True)
    m_slow = m.clone().requires_grad_(True)
    loss, off, diag = fb_measure_loss(m_fast, target_m, discount)
    assert not off.requires_grad and not diag.requires_grad  # the parts are for logging only
    loss.backward()
    _slow_fb(m_slow, target_m, discount)[0].backward()
    torch.testing.assert_close(m_fast.grad, m_slow.grad, rtol=1e-12, atol=1e-12)
    # Closed form: ∂L/∂m^k_ij = Δ^k_ij / (N(N−1)) off the diagonal, −1/N on it.
    delta = m - discount[:, None] * target_m
    eye = torch.eye(big_n, dtype=torch.bool)
    expected = torch.where(eye, torch.full_like(delta, -1.0 / big_n), delta / (big_n * (big_n - 1)))
    torch.testing.assert_close(m_fast.grad, expected, rtol=1e-12, atol=1e-12)
    assert target_m.grad is None and discount.grad is None


def test_fb_measure_loss_gradient_reaches_f_and_b_but_not_the_target() -> None:
    """As the agent calls it: M = F Bᵀ trains both F and B; the target measure comes from no-grad networks."""
    g = torch.Generator().manual_seed(5)
    n, big_n, d = 2, 6, 4
    f = torch.randn(n, big_n, d, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.randn(big_n, d, generator=g, dtype=torch.float64, requires_grad=True)
    target_f = torch.randn(big_n, d, generator=g, dtype=torch.float64, requires_grad=True)
    target_b = torch.randn(big_n, d, generator=g, dtype=torch.float64, requires_grad=True)
    discount = torch.full((big_n,), 0.98, dtype=torch.float64)
    with torch.no_grad():
        target_m = target_f @ target_b.T
    loss, _, _ = fb_measure_loss(f @ b.T, target_m, discount)
    loss.backward()
    f_slow, b_slow = f.detach().clone().requires_grad_(True), b.detach().clone().requires_grad_(True)
    _slow_fb(f_slow @ b_slow.T, target_m, discount)[0].backward()
    torch.testing.assert_close(f.grad, f_slow.grad, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(b.grad, b_slow.grad, rtol=1e-12, atol=1e-12)
    assert f.grad.abs().sum() > 0 and b.grad.abs().sum() > 0
    assert target_f.grad is None and target_b.grad is None


@pytest.mark.parametrize(("big_n", "dim", "seed"), [(2, 1, 0), (3, 4, 1), (6, 3, 2), (8, 5, 3)])
def test_orthonormality_loss_matches_double_loop(big_n: int, dim: int, seed: int) -> None:
    b = torch.randn(big_n, dim, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    b_fast, b_slow = b.clone().requires_grad_(True), b.clone().requires_grad_(True)
    loss = orthonormality_loss(b_fast)
    slow = _slow_ortho(b_slow)[0]
    torch.testing.assert_close(loss, slow, rtol=1e-12, atol=1e-12)
    loss.backward()
    slow.backward()
    torch.testing.assert_close(b_fast.grad, b_slow.grad, rtol=1e-12, atol=1e-12)


def test_orthonormality_loss_exact_small_case() -> None:
    """b = [[1, 0], [1, 1]]: C = [[1, 1], [1, 2]]; off = ½ (1 + 1) / 2 = 0.5, mean diag = 1.5, loss = −1."""
    b = torch.tensor([[1.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    assert orthonormality_loss(b).item() == pytest.approx(-1.0, abs=1e-15)


@pytest.mark.parametrize(("big_n", "dim", "seed"), [(4, 3, 0), (7, 8, 1), (16, 5, 2)])
def test_orthonormality_loss_on_sphere_has_constant_diagonal(big_n: int, dim: int, seed: int) -> None:
    """On the √d sphere C_ii = d, so the loss is ½·off-diagonal − d and only the off-diagonal term trains."""
    raw = torch.randn(big_n, dim, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    raw_a, raw_b = raw.clone().requires_grad_(True), raw.clone().requires_grad_(True)
    b = project_z(raw_a)
    loss = orthonormality_loss(b)
    _, off, diag = _slow_ortho(b.detach())
    assert diag.item() == pytest.approx(dim, rel=1e-12)
    torch.testing.assert_close(loss, off.to(loss) - dim, rtol=1e-12, atol=1e-12)
    loss.backward()
    # The gradient through the sphere projection is that of the off-diagonal part alone.
    _slow_ortho(project_z(raw_b))[1].backward()
    torch.testing.assert_close(raw_a.grad, raw_b.grad, rtol=1e-10, atol=1e-12)


def test_orthonormality_loss_minimum_for_orthogonal_rows() -> None:
    """Rows √d·(orthonormal) give C = d·I: the off-diagonal part vanishes and the loss is exactly −d."""
    dim, big_n = 6, 4
    q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=torch.Generator().manual_seed(9), dtype=torch.float64))
    b = math.sqrt(dim) * q[:big_n]
    assert orthonormality_loss(b).item() == pytest.approx(-dim, abs=1e-12)
