"""The shared network blocks, each checked against a direct re-computation (loops, explicit formulas)."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch import nn

from ufo_core.nn import (
    DenseParallel,
    Discriminator,
    LatentEncoder,
    ParallelLayerNorm,
    ResidualActor,
    ResidualEnsemble,
    init_weights,
    pessimistic,
    project_z,
    residual_embedding,
    sample_action,
    soft_update,
)


def _slow_pessimistic(values: torch.Tensor, kappa: float) -> torch.Tensor:
    n = values.shape[0]
    mean = sum(values[i] for i in range(n)) / n
    if n == 1:
        return mean
    unc = sum((values[i] - values[j]).abs() for i, j in itertools.permutations(range(n), 2)) / (n * n - n)
    return mean - kappa * unc


@pytest.mark.parametrize("n", [1, 2, 3, 5])
@pytest.mark.parametrize("kappa", [0.5, 1.0])
def test_pessimistic_matches_a_double_loop_over_members(n: int, kappa: float) -> None:
    values = torch.randn(n, 7, 3, generator=torch.Generator().manual_seed(n))
    torch.testing.assert_close(pessimistic(values, kappa), _slow_pessimistic(values, kappa))


def test_pessimistic_of_two_members_at_half_kappa_is_their_min() -> None:
    values = torch.randn(2, 100, 1, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(pessimistic(values, 0.5), values.min(dim=0).values)


def test_dense_parallel_equals_separate_matmuls_and_broadcasts_a_shared_input() -> None:
    torch.manual_seed(0)
    layer = DenseParallel(3, 5, 4)
    with torch.no_grad():
        layer.bias.normal_()
    x = torch.randn(3, 6, 5)
    out = layer(x)
    assert out.shape == (3, 6, 4)
    for i in range(3):
        torch.testing.assert_close(out[i], x[i] @ layer.weight[i] + layer.bias[i])
    shared = torch.randn(6, 5)
    torch.testing.assert_close(layer(shared), layer(shared.expand(3, 6, 5)))


@pytest.mark.parametrize(("in_dim", "out_dim"), [(8, 4), (4, 8), (6, 6)])
def test_dense_parallel_members_are_orthogonal_with_gain_sqrt2(in_dim: int, out_dim: int) -> None:
    torch.manual_seed(0)
    w = DenseParallel(3, in_dim, out_dim).weight.detach()
    small = min(in_dim, out_dim)
    gram = w.transpose(1, 2) @ w if in_dim >= out_dim else w @ w.transpose(1, 2)  # the (small x small) Gram
    torch.testing.assert_close(gram, 2.0 * torch.eye(small).expand(3, small, small), atol=1e-5, rtol=0)
    assert not torch.allclose(w[0], w[1])  # members are drawn independently


def test_a_single_member_layer_has_gain_one_like_the_reference_linear() -> None:
    """The actor is built from one-member layers; the reference makes those plain Linears with gain 1."""
    torch.manual_seed(0)
    w = DenseParallel(1, 8, 4).weight.detach()[0]
    torch.testing.assert_close(w.T @ w, torch.eye(4), atol=1e-5, rtol=0)


def test_linear_init_is_orthogonal_gain_one_with_zero_bias() -> None:
    torch.manual_seed(0)
    lin = nn.Linear(10, 4)
    init_weights(lin)
    torch.testing.assert_close(lin.weight @ lin.weight.T, torch.eye(4), atol=1e-5, rtol=0)
    assert torch.all(lin.bias == 0)
    norm = ParallelLayerNorm(2, 3)
    with torch.no_grad():
        norm.weight.fill_(5.0)
    init_weights(norm)
    assert torch.all(norm.weight == 1) and torch.all(norm.bias == 0)


def test_parallel_layer_norm_applies_a_per_member_affine() -> None:
    norm = ParallelLayerNorm(2, 4)
    with torch.no_grad():
        norm.weight.copy_(torch.tensor([1.0, 3.0]).view(2, 1, 1).expand(2, 1, 4))
        norm.bias.copy_(torch.tensor([0.0, -1.0]).view(2, 1, 1).expand(2, 1, 4))
    x = torch.randn(5, 4)
    base = (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, unbiased=False, keepdim=True) + 1e-5)
    out = norm(x)
    torch.testing.assert_close(out[0], base)
    torch.testing.assert_close(out[1], 3 * base - 1)


def test_residual_embedding_requires_depth_two() -> None:
    with pytest.raises(ValueError):
        residual_embedding(1, 4, 8, 1)
    assert len(residual_embedding(1, 4, 8, 5)) == 5


def test_residual_ensemble_members_are_independent() -> None:
    torch.manual_seed(0)
    net = ResidualEnsemble(6, 4, 3, 5, hidden=16, depth=2, embed_depth=3, ensemble=3)
    obs, z, act = torch.randn(8, 6), torch.randn(8, 4), torch.randn(8, 3)
    before = net(obs, z, act).detach()
    assert before.shape == (3, 8, 5)
    with torch.no_grad():
        for p in net.parameters():
            p[1].add_(0.1 * torch.randn_like(p[1]))
    after = net(obs, z, act).detach()
    torch.testing.assert_close(after[0], before[0], rtol=0, atol=0)
    torch.testing.assert_close(after[2], before[2], rtol=0, atol=0)
    assert not torch.allclose(after[1], before[1])


def test_single_member_ensemble_keeps_the_member_axis() -> None:
    net = ResidualEnsemble(6, 4, 3, 1, hidden=16, depth=1, embed_depth=2, ensemble=1)
    assert net(torch.randn(8, 6), torch.randn(8, 4), torch.randn(8, 3)).shape == (1, 8, 1)


def test_actor_mean_is_bounded_and_shaped() -> None:
    torch.manual_seed(0)
    actor = ResidualActor(6, 4, 3, hidden=16, depth=2, embed_depth=2)
    mean = actor(10 * torch.randn(32, 6), torch.randn(32, 4))
    assert mean.shape == (32, 3)
    assert torch.all(mean.abs() < 1)


def test_sample_action_is_bounded_with_an_identity_straight_through_gradient() -> None:
    mean = torch.tensor([[-0.999, 0.0, 0.5, 0.999]] * 64, requires_grad=True)
    action = sample_action(mean, std=2.0, clip=None, generator=torch.Generator().manual_seed(0))
    assert torch.all(action.abs() <= 1 - 1e-6)
    assert torch.any(action.detach().abs() >= 1 - 1e-6)  # some samples were clamped ...
    (action * torch.arange(4.0)).sum().backward()
    torch.testing.assert_close(mean.grad, torch.arange(4.0).expand(64, 4))  # ... yet d action / d mean = I


def test_sample_action_noise_is_clipped_and_seeded() -> None:
    mean = torch.zeros(256, 5)
    a = sample_action(mean, std=1.0, clip=0.3, generator=torch.Generator().manual_seed(1))
    b = sample_action(mean, std=1.0, clip=0.3, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b)
    assert a.abs().max() == pytest.approx(0.3)
    expected = (torch.randn(256, 5, generator=torch.Generator().manual_seed(1)) * 0.7).clamp(-0.3, 0.3)
    torch.testing.assert_close(sample_action(mean, 0.7, 0.3, torch.Generator().manual_seed(1)), expected)


def test_soft_update_matches_the_polyak_formula_and_copies_buffers() -> None:
    torch.manual_seed(0)
    online = nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4))
    target = nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4))
    online[1].running_mean.fill_(2.0)
    pairs = zip(target.parameters(), online.parameters(), strict=True)
    expected = [(1 - 0.1) * t.detach().clone() + 0.1 * o.detach() for t, o in pairs]
    soft_update(target, online, 0.1)
    for got, want in zip(target.parameters(), expected, strict=True):
        torch.testing.assert_close(got, want)
    assert torch.all(target[1].running_mean == 2.0)


def test_latent_encoder_projects_onto_the_sqrt_d_sphere() -> None:
    torch.manual_seed(0)
    enc = LatentEncoder(7, 16, hidden=32, hidden_layers=2)
    z = enc(torch.randn(10, 7))
    torch.testing.assert_close(z.norm(dim=-1), torch.full((10,), 4.0))
    raw = LatentEncoder(7, 16, hidden=32, norm=False)(torch.randn(10, 7))
    assert not torch.allclose(raw.norm(dim=-1), torch.full((10,), 4.0))
    v = torch.randn(3, 9)
    torch.testing.assert_close(project_z(v), 3.0 * v / v.norm(dim=-1, keepdim=True))


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def paper_models() -> dict[str, nn.Module]:
    """The paper-scale networks, built on the meta device: shapes and counts without allocating ~1 GB."""
    with torch.device("meta"):
        return {
            "forward": ResidualEnsemble(928, 256, 29, 256, hidden=2048, depth=6, embed_depth=6, ensemble=2),
            "critic": ResidualEnsemble(928, 256, 29, 1, hidden=2048, depth=6, embed_depth=6, ensemble=2),
            "actor": ResidualActor(465, 256, 29, hidden=2048, depth=6, embed_depth=2),
            "discriminator": Discriminator(527, 256, hidden=1024, hidden_layers=3),
            "backward": LatentEncoder(527, 256, hidden=256, hidden_layers=1),
        }


@pytest.mark.parametrize(
    ("name", "members", "millions"),
    [("forward", 2, 67.9), ("critic", 2, 67.4), ("actor", 1, 31.9), ("discriminator", 1, 2.9), ("backward", 1, 0.2)],
)
def test_paper_scale_parameter_counts(paper_models: dict[str, nn.Module], name: str, members: int,
                                      millions: float) -> None:
    per_member = _count(paper_models[name]) / members
    assert per_member / 1e6 == pytest.approx(millions, abs=0.1)


def test_critic_of_two_members_has_134_8m_parameters(paper_models: dict[str, nn.Module]) -> None:
    assert _count(paper_models["critic"]) / 1e6 == pytest.approx(134.8, abs=0.1)


def test_forward_map_parameter_count_by_hand(paper_models: dict[str, nn.Module]) -> None:
    """The exact count, from the architecture description (LayerNorm 2i, dense i*o + o per member)."""

    def block(i: int, o: int) -> int:
        return 2 * i + i * o + o

    def embedding(i: int, h: int, depth: int) -> int:
        return block(i, h) + (depth - 2) * block(h, h) + block(h, h // 2)

    per_member = embedding(928 + 256, 2048, 6) + embedding(928 + 29, 2048, 6) + 6 * block(2048, 2048)
    per_member += block(2048, 256)
    assert _count(paper_models["forward"]) == 2 * per_member
    assert math.isclose(per_member / 1e6, 67.93, abs_tol=0.01)


def _grads(fn, *tensors):
    leaves = [t.detach().clone().requires_grad_(True) for t in tensors]
    out = fn(*leaves)
    (out * torch.linspace(-1, 1, out.numel()).view_as(out).to(out.dtype)).sum().backward()
    return out.detach(), [t.grad for t in leaves]


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
@pytest.mark.parametrize("shape", [(2, 6, 957, 29), (1, 4, 465, 16), (2, 3, 16, 1), (2, 5, 16, 24)])
def test_aligned_gemms_give_the_unpadded_values_and_gradients(shape, dtype):
    """The padded GEMMs (aligned widths for cuBLAS's Hopper kernels) add exact zeros: values and gradients of
    the unpadded tensors equal the plain ops', and a padded output keeps the plain shape."""
    from ufo_core.nn.layers import aligned_baddbmm, aligned_linear

    n, batch, d_in, d_out = shape
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, batch, d_in, generator=g).to(dtype)
    w = torch.randn(n, d_in, d_out, generator=g).to(dtype)
    b = torch.randn(n, 1, d_out, generator=g).to(dtype)
    tol = {"atol": 1e-10, "rtol": 1e-10} if dtype == torch.float64 else {"atol": 0.1, "rtol": 2e-2}
    plain, plain_grads = _grads(torch.baddbmm, b, x, w)
    padded, padded_grads = _grads(aligned_baddbmm, b, x, w)
    assert padded.shape == plain.shape == (n, batch, d_out)
    torch.testing.assert_close(padded, plain, **tol)
    for got, want in zip(padded_grads, plain_grads, strict=True):
        assert got.shape == want.shape
        torch.testing.assert_close(got, want, **tol)

    x2, w2, b2 = x[0], w[0].T.contiguous(), b[0, 0]  # nn.Linear's layout: weight (out, in)
    plain, plain_grads = _grads(torch.nn.functional.linear, x2, w2, b2)
    padded, padded_grads = _grads(aligned_linear, x2, w2, b2)
    torch.testing.assert_close(padded, plain, **tol)
    for got, want in zip(padded_grads, plain_grads, strict=True):
        torch.testing.assert_close(got, want, **tol)


def test_aligned_linear_keeps_the_double_backward_of_a_gradient_penalty():
    """The discriminator's gradient penalty differentiates its input gradient: the padded path must too."""
    from ufo_core.nn.layers import aligned_linear

    g = torch.Generator().manual_seed(1)
    w = torch.randn(5, 13, generator=g, dtype=torch.float64, requires_grad=True)
    x = torch.randn(7, 13, generator=g, dtype=torch.float64, requires_grad=True)

    def penalty(linear):
        out = torch.tanh(linear(x, w, None)).sum()
        (grad_x,) = torch.autograd.grad(out, x, create_graph=True)
        return torch.autograd.grad(grad_x.square().sum(), w)[0]

    torch.testing.assert_close(penalty(aligned_linear), penalty(torch.nn.functional.linear))
