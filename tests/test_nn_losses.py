"""Discriminator loss and gradient penalty, and the reward/observation normalizers, against direct computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ufo_core.nn import Discriminator, ObsNormalizer, RewardScaler, discriminator_loss, gradient_penalty

OBS, Z, B = 5, 3, 12


@pytest.fixture
def disc() -> Discriminator:
    torch.manual_seed(0)
    return Discriminator(OBS, Z, hidden=16, hidden_layers=2).double()


@pytest.fixture
def batches() -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(3)
    return tuple(torch.randn(B, d, generator=g, dtype=torch.float64) for d in (OBS, Z, OBS, Z))


def _slow_gradient_penalty(disc: Discriminator, e_obs, e_z, t_obs, t_z, seed: int) -> torch.Tensor:
    """One sample at a time: interpolate, differentiate that sample's logit, square the norm's distance to 1."""
    alpha = torch.rand(B, 1, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    terms = []
    for i in range(B):
        a = alpha[i, 0].item()
        obs = (a * e_obs[i] + (1 - a) * t_obs[i]).unsqueeze(0).requires_grad_(True)
        z = (a * e_z[i] + (1 - a) * t_z[i]).unsqueeze(0).requires_grad_(True)
        g_obs, g_z = torch.autograd.grad(disc(obs, z)[0, 0], (obs, z))
        norm = math.sqrt(float((g_obs**2).sum() + (g_z**2).sum()))
        terms.append((norm - 1) ** 2)
    return torch.tensor(sum(terms) / B, dtype=torch.float64)


def test_gradient_penalty_matches_a_per_sample_computation(disc, batches) -> None:
    gp = gradient_penalty(disc, *batches, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(gp, _slow_gradient_penalty(disc, *batches, seed=7))
    gp.backward()  # create_graph: the penalty itself trains the discriminator
    # every parameter but the output bias (which cannot change d logit / d input) is in the penalty's graph
    params = list(disc.parameters())[:-1]
    assert disc.net[-1].bias.grad is None
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in params)
    assert disc.net[0].weight.grad.abs().sum() > 0


def test_discriminator_loss_is_bce_on_logits_plus_the_penalty(disc, batches) -> None:
    e_obs, e_z, t_obs, t_z = batches
    loss, metrics = discriminator_loss(disc, *batches, gp_coef=10.0, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        d_expert = torch.sigmoid(disc(e_obs, e_z))
        d_train = torch.sigmoid(disc(t_obs, t_z))
    bce = -torch.log(d_expert).mean() - torch.log(1 - d_train).mean()
    gp = _slow_gradient_penalty(disc, *batches, seed=7)
    torch.testing.assert_close(loss.detach(), bce + 10.0 * gp)
    assert {k: float(v) for k, v in metrics.items()} == pytest.approx({
        "disc_loss": float(bce + 10.0 * gp),
        "disc_expert_logit": float(torch.logit(d_expert).mean()),
        "disc_train_logit": float(torch.logit(d_train).mean()),
        "disc_gp": float(gp),
    })
    assert all(isinstance(v, torch.Tensor) and not v.requires_grad for v in metrics.values())


def test_discriminator_reward_is_the_clamped_logit(disc) -> None:
    obs, z = torch.randn(6, OBS, dtype=torch.float64), torch.randn(6, Z, dtype=torch.float64)
    logit = disc(obs, z)
    assert logit.shape == (6, 1)
    torch.testing.assert_close(disc.reward(obs, z), logit)
    with torch.no_grad():
        disc.net[-1].bias.fill_(100.0)
    bound = math.log(1 - 1e-7) - math.log(1e-7)
    torch.testing.assert_close(disc.reward(obs, z), torch.full((6, 1), bound, dtype=torch.float64))


def _numpy_reward_scaler(batches: list[np.ndarray], tau: float, eps: float) -> list[np.ndarray]:
    m = s = 0.0
    out = []
    for k, r in enumerate(batches, start=1):
        m = tau * m + (1 - tau) * r.mean()
        s = tau * s + (1 - tau) * (r**2).mean()
        em, es = m / (1 - tau**k), s / (1 - tau**k)
        out.append(r / np.sqrt(max(es - em**2, eps)))
    return out


def test_reward_scaler_matches_a_numpy_ema_with_bias_correction() -> None:
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=3.0 + k, scale=0.5 + 0.2 * k, size=64).astype(np.float32) for k in range(20)]
    scaler = RewardScaler(tau=0.9)
    got = [scaler(torch.from_numpy(r)).numpy() for r in batches]
    for g, want, r in zip(got, _numpy_reward_scaler(batches, 0.9, 1e-8), batches, strict=True):
        np.testing.assert_allclose(g, want, rtol=1e-5)
        assert np.all(np.sign(g) == np.sign(r))  # scaled, never re-centred
    assert float(scaler.count) == 20 and "count" in scaler.state_dict()


def test_reward_scaler_in_eval_mode_does_not_update() -> None:
    scaler = RewardScaler().eval()
    r = torch.randn(32) * 5
    torch.testing.assert_close(scaler(r), r)  # no statistics yet: unchanged
    scaler.train()
    scaler(r)
    state = {k: v.clone() for k, v in scaler.state_dict().items()}
    scaler.eval()
    first = scaler(10 * r)
    torch.testing.assert_close(scaler(10 * r), first)
    for k, v in scaler.state_dict().items():
        torch.testing.assert_close(v, state[k])
    # after one batch the bias-corrected estimate is that batch's own (population) variance
    torch.testing.assert_close(scaler(r), r / r.double().var(unbiased=False).sqrt().float())


def test_obs_normalizer_standardises_known_keys_and_passes_others_through() -> None:
    g = torch.Generator().manual_seed(0)
    mu, sigma = torch.tensor([3.0, -2.0, 10.0]), torch.tensor([0.5, 4.0, 2.0])
    norm = ObsNormalizer({"state": 3, "goal": 2})
    for _ in range(600):  # momentum 0.01: the running estimate converges within a few hundred updates
        norm.update({"state": mu + sigma * torch.randn(256, 3, generator=g), "extra": torch.zeros(4, 9)})
    fresh = mu + sigma * torch.randn(20_000, 3, generator=g)
    passthrough = torch.randn(5, 7)
    out = norm({"state": fresh, "other": passthrough})
    assert set(out) == {"state", "other"} and out["other"] is passthrough
    torch.testing.assert_close(out["state"].mean(0), torch.zeros(3), atol=0.05, rtol=0)
    torch.testing.assert_close(out["state"].std(0), torch.ones(3), atol=0.05, rtol=0)
    # "goal" never appeared in a batch: its statistics are still the identity
    torch.testing.assert_close(norm({"goal": fresh[:, :2]})["goal"], fresh[:, :2] / math.sqrt(1 + 1e-5))


def test_obs_normalizer_with_momentum_one_uses_the_last_batch_and_any_leading_dims() -> None:
    norm = ObsNormalizer({"x": 4}, momentum=1.0)
    x = 7.0 + 3.0 * torch.randn(8, 50, 4, generator=torch.Generator().manual_seed(1))
    norm.update({"x": x})
    out = norm({"x": x})["x"]
    assert out.shape == x.shape
    flat = x.reshape(-1, 4)
    expected = (x - flat.mean(0)) / torch.sqrt(flat.var(0, unbiased=True) + 1e-5)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("training", [True, False])
def test_obs_normalizer_leaves_the_training_flag_alone(training: bool) -> None:
    norm = ObsNormalizer({"x": 2}, momentum=1.0).train(training)
    x = torch.randn(16, 2)
    norm.update({"x": x})
    assert norm.training is training and all(m.training is training for m in norm.modules())
    before = norm({"x": x})["x"]
    norm({"x": 5 * x})  # normalising never touches the statistics, in either mode
    torch.testing.assert_close(norm({"x": x})["x"], before)
