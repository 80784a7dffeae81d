"""TeCH's math against direct computations: the TE objective (distance term, slack of both geometries, λ held
fixed), the dual update through a real Adam step on log λ, the goal-progress reward, and the discounted
tracking window."""

from __future__ import annotations

import math

import pytest
import torch
from ufo_tech.losses import (
    discounted_window,
    dual_loss,
    latent_distance,
    progress_reward,
    step_slack,
    te_objective,
    tracking_weights,
)

from ufo_core.nn.layers import project_z


def _slow_te(x, y, g, lam, scale, beta, geometry, slack):
    """J = mean_i[−softplus_β(S − d_i)] + λ·mean_i c_i, one sample and one coordinate at a time."""
    n, dim = x.shape
    js, cs, ds = 0.0, [], []
    for i in range(n):
        dist_sq = sum((x[i, k] - g[i, k]) ** 2 for k in range(dim))
        d = math.sqrt(max(float(dist_sq), 1e-6))
        step = sum((y[i, k] - x[i, k]) ** 2 for k in range(dim))
        step = float(step) / dim if geometry == "sphere" else float(step)
        c = min(1.0 - step, slack)
        js += -math.log1p(math.exp(beta * (scale - d))) / beta / n
        cs.append(c)
        ds.append(d)
    return js + lam * sum(cs) / n, torch.tensor(cs, dtype=torch.float64), torch.tensor(ds, dtype=torch.float64)


@pytest.mark.parametrize("geometry", ["sphere", "free"])
@pytest.mark.parametrize(("n", "dim", "scale", "beta", "slack", "seed"),
                         [(5, 4, 500.0, 0.01, 1.0, 0), (7, 3, 3.0, 2.0, 1e-3, 1), (4, 16, 10.0, 0.5, 0.2, 2)])
def test_te_objective_matches_direct_computation(geometry, n, dim, scale, beta, slack, seed):
    gen = torch.Generator().manual_seed(seed)
    x, g = torch.randn(n, dim, generator=gen, dtype=torch.float64), torch.randn(n, dim, generator=gen,
                                                                                  dtype=torch.float64)
    y = x + 0.6 * torch.randn(n, dim, generator=gen, dtype=torch.float64)  # some steps violate, some hold
    g[0] = x[0]  # a pseudo-goal equal to its state: d is clamped to sqrt(1e-6)
    lam = 37.5
    j, c, d = te_objective(x, y, g, torch.tensor(lam, dtype=torch.float64), scale=scale, beta=beta, geometry=geometry,
                           slack=slack)
    slow_j, slow_c, slow_d = _slow_te(x, y, g, lam, scale, beta, geometry, slack)
    assert j.item() == pytest.approx(slow_j, rel=1e-10, abs=1e-10)
    torch.testing.assert_close(c, slow_c)
    torch.testing.assert_close(d, slow_d)
    assert d[0].item() == pytest.approx(1e-3)


def test_te_objective_holds_lambda_fixed_and_its_distance_term_pushes_pairs_apart():
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(6, 5, generator=gen, dtype=torch.float64, requires_grad=True)
    y, g = torch.randn(6, 5, generator=gen, dtype=torch.float64), torch.randn(6, 5, generator=gen, dtype=torch.float64)
    lam = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    j, _, _ = te_objective(x, y, g, lam, scale=500.0, beta=0.01, geometry="free")
    j.backward()
    assert lam.grad is None  # λ enters detached: only the dual loss trains it
    # ∂J/∂x through the distance term alone (y = x makes the slack 1 with zero gradient, so λ drops out)
    x2 = x.detach().clone().requires_grad_(True)
    j2, c2, _ = te_objective(x2, x2.detach(), g, 5.0, scale=500.0, beta=0.01, geometry="free")
    j2.backward()
    assert torch.all(c2 == 1.0)
    # gradient ascent on J moves x away from g: σ(β(S − d)) (x − g) / (N d), all along x − g
    d = (x2.detach() - g).norm(dim=-1, keepdim=True)
    expected = torch.sigmoid(0.01 * (500.0 - d)) * (x2.detach() - g) / (6 * d)
    torch.testing.assert_close(x2.grad, expected)


def test_slack_geometries_differ_by_the_dimension():
    """The reference's sphere form allows ||Δφ||² ≤ d; the free (TLDR) form allows ||Δφ||² ≤ 1."""
    dim = 16
    x = torch.zeros(1, dim)
    y = torch.full((1, dim), math.sqrt(0.5))  # ||Δφ||² = 8 = d/2
    assert step_slack(x, y, "sphere").item() == pytest.approx(0.5)
    assert step_slack(x, y, "free").item() == pytest.approx(1 - 8)
    assert step_slack(x, x, "free", slack=1e-3).item() == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="geometry"):
        step_slack(x, y, "ball")  # type: ignore[arg-type]


def test_latent_distance_is_the_clamped_euclidean_norm():
    a, b = torch.tensor([[0.0, 3.0], [1.0, 1.0]]), torch.tensor([[4.0, 0.0], [1.0, 1.0]])
    torch.testing.assert_close(latent_distance(a, b), torch.tensor([5.0, 1e-3]))


def _dual_run(violation: float, steps: int, lr: float = 0.05) -> list[float]:
    """log λ after each of `steps` Adam steps on the dual loss, with slack c = 1 − step² from real embeddings."""
    log_lam = torch.nn.Parameter(torch.tensor(math.log(3000.0)))
    opt = torch.optim.Adam([log_lam], lr=lr)
    x = torch.zeros(32, 4)
    y = torch.full((32, 4), math.sqrt(1.0 + violation) / 2)  # ||Δφ||² = 1 + violation
    out = []
    for _ in range(steps):
        c = step_slack(x, y, "free")
        opt.zero_grad()
        loss = dual_loss(log_lam, c)
        loss.backward()
        assert log_lam.grad.item() == pytest.approx(c.mean().item())  # ∂/∂log λ = mean(c)
        opt.step()
        out.append(log_lam.item())
    return out


def test_dual_update_raises_lambda_while_violated_and_lowers_it_otherwise():
    start = math.log(3000.0)
    violated = _dual_run(violation=0.5, steps=5)  # c = −0.5 < 0
    held = _dual_run(violation=-0.5, steps=5)  # c = +0.5 > 0
    assert all(b > a for a, b in zip([start, *violated], violated, strict=False))
    assert all(b < a for a, b in zip([start, *held], held, strict=False))
    # Adam's first step is lr·sign(gradient): exactly one learning rate up / down
    assert violated[0] == pytest.approx(start + 0.05, abs=1e-6)
    assert held[0] == pytest.approx(start - 0.05, abs=1e-6)


def test_dual_loss_sends_no_gradient_to_the_encoder():
    gen = torch.Generator().manual_seed(4)
    x = torch.randn(8, 3, generator=gen, requires_grad=True)
    y, g = torch.randn(8, 3, generator=gen), torch.randn(8, 3, generator=gen)
    log_lam = torch.nn.Parameter(torch.tensor(1.0))
    j, c, _ = te_objective(x, y, g, log_lam.exp(), scale=500.0, beta=0.01, geometry="sphere")
    (grad_te,) = torch.autograd.grad(-j, x, retain_graph=True)
    (grad_both,) = torch.autograd.grad(-j + dual_loss(log_lam, c), x)
    torch.testing.assert_close(grad_both, grad_te)


def test_progress_reward_matches_direct_computation():
    gen = torch.Generator().manual_seed(5)
    z, s, s2 = (torch.randn(9, 6, generator=gen, dtype=torch.float64) for _ in range(3))
    expected = torch.tensor([math.dist(z[i].tolist(), s[i].tolist()) - math.dist(z[i].tolist(), s2[i].tolist())
                             for i in range(9)], dtype=torch.float64)
    torch.testing.assert_close(progress_reward(z, s, s2), expected)
    # a step of length δ straight towards the goal earns δ; away from it, −δ; staying, 0
    goal, here = torch.tensor([[10.0, 0.0]]), torch.tensor([[0.0, 0.0]])
    assert progress_reward(goal, here, torch.tensor([[0.25, 0.0]])).item() == pytest.approx(0.25)
    assert progress_reward(goal, here, torch.tensor([[-0.25, 0.0]])).item() == pytest.approx(-0.25)
    assert progress_reward(goal, here, here).item() == 0.0


def test_tracking_weights_are_normalised_discounts():
    torch.testing.assert_close(tracking_weights(0, 0.9), torch.tensor([1.0]))
    torch.testing.assert_close(tracking_weights(3, 1.0), torch.full((4,), 0.25))
    torch.testing.assert_close(tracking_weights(2, 0.5), torch.tensor([4.0, 2.0, 1.0]) / 7)
    with pytest.raises(ValueError):
        tracking_weights(-1, 0.5)
    with pytest.raises(ValueError):
        tracking_weights(2, 0.0)


@pytest.mark.parametrize(("horizon", "discount"), [(0, 1.0), (3, 0.7), (7, 1.0), (12, 0.9)])
def test_discounted_window_matches_direct_sum(horizon: int, discount: float):
    gen = torch.Generator().manual_seed(horizon)
    phi = torch.randn(2, 10, 4, generator=gen)  # (worlds, T, d)
    w = tracking_weights(horizon, discount)
    z = discounted_window(phi, w)
    expected = torch.zeros_like(phi)
    for b in range(2):
        for t in range(10):
            for k in range(horizon + 1):
                expected[b, t] += w[k] * phi[b, min(t + k, 9)]  # past the end: the last frame
    torch.testing.assert_close(z, expected)
    torch.testing.assert_close(discounted_window(phi[0], w), expected[0])  # no leading dims
    # a constant sequence on the sphere stays where it is after projection
    const = project_z(torch.randn(1, 4, generator=gen)).expand(10, 4)
    torch.testing.assert_close(project_z(discounted_window(const, w)), const)
