"""Latent tools: sphere sampling, the goal / expert / random mixture (each source recognisable by
construction), relabeling, and the z ring buffer against a plain Python model of a bounded queue."""

from __future__ import annotations

import math
from collections import deque

import pytest
import torch

from ufo_core.agents.latent import ZBuffer, mix_latents, relabel, sample_sphere

CPU = torch.device("cpu")


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("dim", [2, 8, 32])
def test_sample_sphere_radius_and_isotropy(dim: int) -> None:
    n = 20_000
    z = sample_sphere(n, dim, generator=_gen(dim), device=CPU)
    assert z.shape == (n, dim) and z.dtype == torch.float32
    torch.testing.assert_close(z.norm(dim=1), torch.full((n,), math.sqrt(dim)), rtol=1e-5, atol=1e-5)
    # Uniform on the √d sphere: E[z] = 0 and E[z zᵀ] = I (each coordinate has variance 1), so the empirical
    # mean has standard error 1/√n ≈ 0.007 and the second moments ≈ √(2/n) ≈ 0.01.
    assert z.mean(0).abs().max() < 0.04
    cov = z.T @ z / n
    torch.testing.assert_close(cov, torch.eye(dim), rtol=0, atol=0.06)


def test_sample_sphere_is_reproducible() -> None:
    a = sample_sphere(10, 4, generator=_gen(1), device=CPU)
    b = sample_sphere(10, 4, generator=_gen(1), device=CPU)
    c = sample_sphere(10, 4, generator=_gen(2), device=CPU)
    assert torch.equal(a, b) and not torch.equal(a, c)


def _sources(n: int, dim: int, n_expert: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Goal row i is (1000 + i, 1, 0, ...), expert row j is (−1000 − j, 2, 0, ...): far off any sphere point."""
    goal = torch.zeros(n, dim)
    goal[:, 0], goal[:, 1] = 1000 + torch.arange(n, dtype=torch.float32), 1
    expert = torch.zeros(n_expert, dim)
    expert[:, 0], expert[:, 1] = -1000 - torch.arange(n_expert, dtype=torch.float32), 2
    return goal, expert


def _classify(out: torch.Tensor, goal: torch.Tensor, expert: torch.Tensor):
    """Masks of rows that are exactly some goal row, exactly some expert row, or a √d sphere point; and the
    goal / expert index each came from (−1 elsewhere)."""
    is_goal = (out[:, 0] >= 1000) & (out[:, 1] == 1)
    is_expert = (out[:, 0] <= -1000) & (out[:, 1] == 2)
    goal_idx = torch.where(is_goal, out[:, 0] - 1000, -1).long()
    expert_idx = torch.where(is_expert, -1000 - out[:, 0], -1).long()
    assert torch.equal(out[is_goal], goal[goal_idx[is_goal]])
    assert torch.equal(out[is_expert], expert[expert_idx[is_expert]])
    is_random = ~is_goal & ~is_expert
    dim = out.shape[1]
    torch.testing.assert_close(out[is_random].norm(dim=1), torch.full((int(is_random.sum()),), math.sqrt(dim)))
    return is_goal, is_expert, is_random, goal_idx, expert_idx


@pytest.mark.parametrize(("goal_ratio", "expert_ratio"), [(0.2, 0.6), (0.5, 0.1), (0.0, 0.3), (0.25, 0.75)])
def test_mix_latents_proportions_and_sources(goal_ratio: float, expert_ratio: float) -> None:
    n, dim = 20_000, 4
    goal, expert = _sources(n, dim, n + 37)  # more expert rows than samples: a subset of them is used
    out = mix_latents(goal, expert, goal_ratio=goal_ratio, expert_ratio=expert_ratio, generator=_gen(3))
    assert out.shape == (n, dim)
    is_goal, is_expert, is_random, goal_idx, expert_idx = _classify(out, goal, expert)
    for mask, p in ((is_goal, goal_ratio), (is_expert, expert_ratio), (is_random, 1 - goal_ratio - expert_ratio)):
        sd = math.sqrt(n * p * (1 - p))
        assert abs(int(mask.sum()) - n * p) <= 5 * sd + 1e-9
    # Rows are drawn without replacement: no goal or expert row is used twice.
    assert goal_idx[is_goal].unique().numel() == int(is_goal.sum())
    assert expert_idx[is_expert].unique().numel() == int(is_expert.sum())
    # Goal rows are shuffled: a sample's latent is (almost never) its own goal (a random permutation has one
    # fixed point on average).
    own = (goal_idx == torch.arange(n)) & is_goal
    assert int(own.sum()) <= 5


def test_mix_latents_extremes() -> None:
    n, dim = 500, 3
    goal, expert = _sources(n, dim, n)
    all_goal = mix_latents(goal, expert, goal_ratio=1.0, expert_ratio=0.0, generator=_gen(0))
    assert torch.equal(all_goal[all_goal[:, 0].argsort()], goal)  # a permutation of the goal rows
    assert not torch.equal(all_goal, goal)
    all_expert = mix_latents(goal, expert, goal_ratio=0.0, expert_ratio=1.0, generator=_gen(0))
    assert torch.equal(all_expert[(-all_expert[:, 0]).argsort()], expert)
    all_random = mix_latents(goal, expert, goal_ratio=0.0, expert_ratio=0.0, generator=_gen(0))
    torch.testing.assert_close(all_random.norm(dim=1), torch.full((n,), math.sqrt(dim)))
    assert torch.equal(mix_latents(goal, expert, goal_ratio=0.3, expert_ratio=0.3, generator=_gen(4)),
                       mix_latents(goal, expert, goal_ratio=0.3, expert_ratio=0.3, generator=_gen(4)))


@pytest.mark.parametrize(("goal_ratio", "expert_ratio"), [(-0.1, 0.5), (0.5, -0.01), (0.6, 0.5), (1.5, 0.0),
                                                          (0.0, 1.01)])
def test_mix_latents_invalid_ratios(goal_ratio: float, expert_ratio: float) -> None:
    goal, expert = _sources(8, 3, 8)
    with pytest.raises(ValueError):
        mix_latents(goal, expert, goal_ratio=goal_ratio, expert_ratio=expert_ratio, generator=_gen(0))


@pytest.mark.parametrize("ratio", [0.0, 0.3, 0.8, 1.0])
def test_relabel_replaces_whole_rows_with_the_given_probability(ratio: float) -> None:
    n, dim = 20_000, 3
    stored = torch.zeros(n, dim)
    mixed = torch.arange(n, dtype=torch.float32)[:, None].expand(n, dim) + 1  # row i is all i + 1
    out = relabel(stored, mixed, ratio, generator=_gen(5))
    replaced = (out != 0).all(1)
    assert torch.equal(replaced, (out != 0).any(1))  # whole rows, never a mix of both
    assert torch.equal(out[replaced], mixed[replaced])  # row i gets mixed row i
    assert torch.equal(out[~replaced], stored[~replaced])
    k = int(replaced.sum())
    if ratio in (0.0, 1.0):
        assert k == n * ratio
    else:
        assert abs(k - n * ratio) <= 5 * math.sqrt(n * ratio * (1 - ratio))


def _ids(buf: ZBuffer) -> list[int]:
    return sorted(int(v) for v in buf.storage[: buf.size, 0].tolist())


def _rows(start: int, count: int, dim: int = 2) -> torch.Tensor:
    """Rows with ids start..start+count−1 (id in column 0, −id in column 1)."""
    ids = torch.arange(start, start + count, dtype=torch.float32)
    return torch.stack([ids, -ids], dim=1)[:, :dim]


def test_zbuffer_ring_matches_a_bounded_queue() -> None:
    capacity = 5
    buf = ZBuffer(capacity, 2, CPU)
    model: deque[int] = deque(maxlen=capacity)
    next_id = 1
    for count in (2, 1, 3, 0, 4, 5, 7, 1, 12, 2):
        buf.add(_rows(next_id, count))
        model.extend(range(next_id, next_id + count))
        next_id += count
        assert buf.size == len(model)
        assert _ids(buf) == sorted(model)
        stored = buf.storage[: buf.size]
        assert torch.equal(stored[:, 1], -stored[:, 0])  # rows stay whole
    assert buf.size == capacity


def test_zbuffer_samples_only_the_filled_part_uniformly() -> None:
    buf = ZBuffer(10, 2, CPU)
    with pytest.raises(ValueError):
        buf.sample(1, generator=_gen(0))
    buf.add(_rows(1, 3))
    n = 9000
    draws = buf.sample(n, generator=_gen(1))
    assert draws.shape == (n, 2)
    counts = torch.bincount(draws[:, 0].long(), minlength=4)
    assert counts[0] == 0  # the unwritten zero rows are never drawn
    expected = n / 3
    assert (counts[1:] - expected).abs().max() < 5 * math.sqrt(expected)


def test_zbuffer_detaches() -> None:
    buf = ZBuffer(4, 2, CPU)
    z = _rows(1, 2).requires_grad_(True)
    buf.add(z * 1)
    assert not buf.storage.requires_grad
    assert _ids(buf) == [1, 2]


def test_zbuffer_state_round_trip() -> None:
    src = ZBuffer(6, 2, CPU)
    src.add(_rows(1, 5))
    src.add(_rows(6, 3))  # wrapped: ids 3..8 stored, the ring position is not 0
    state = src.state_dict()
    dst = ZBuffer(6, 2, CPU)
    dst.load_state_dict(state)
    assert (dst.size, dst.cursor) == (src.size, src.cursor)
    assert torch.equal(dst.sample(50, generator=_gen(2)), src.sample(50, generator=_gen(2)))
    # The state is a snapshot and the ring position came with it: both continue identically.
    for buf in (src, dst):
        buf.add(_rows(100, 3))
    assert torch.equal(dst.storage, src.storage)
    assert _ids(dst) == [6, 7, 8, 100, 101, 102]
    assert sorted(state["storage"][:, 0].tolist()) == [3, 4, 5, 6, 7, 8]  # unchanged by the later adds
