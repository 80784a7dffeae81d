"""The trajectory replay buffer: every stored value encodes its (step, world), so a sample can be decoded and
checked against the rows that should be sampleable: successors are the same world's next step, episode ends
and the newest row are never drawn, draws are uniform over valid transitions (also after the ring wrapped),
bfloat16 storage rounds, and state round trips reproduce the same draws."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import torch

from ufo_core.train.replay import ReplayBuffer
from ufo_core.train.state_io import load_state, save_state

CPU = torch.device("cpu")


def _step(t: int, num_envs: int) -> dict[str, torch.Tensor]:
    """Vector step `t`: obs/state = [t, world, t + world/100], action = [−t], id = 1000·t + world (int64)."""
    e = torch.arange(num_envs, dtype=torch.float32)
    return {"obs/state": torch.stack([torch.full_like(e, float(t)), e, t + e / 100], dim=-1),
            "action": torch.full((num_envs, 1), -float(t)),
            "id": 1000 * t + torch.arange(num_envs, dtype=torch.int64)}


def _fill(buf: ReplayBuffer, steps: int, done_fn=lambda t, e: False, start: int = 0) -> dict[tuple[int, int], bool]:
    """Add steps start..start+steps−1; returns done[(t, e)] for every row added."""
    dones = {}
    for t in range(start, start + steps):
        d = torch.tensor([bool(done_fn(t, e)) for e in range(buf.num_envs)])
        buf.add(_step(t, buf.num_envs), d)
        dones.update({(t, e): bool(d[e]) for e in range(buf.num_envs)})
    return dones


def _valid(dones: dict[tuple[int, int], bool], total_steps: int, slots: int) -> set[tuple[int, int]]:
    """Independent truth: rows still stored (the last `slots` steps), minus the newest step, minus ends."""
    kept = range(max(0, total_steps - slots), total_steps - 1)
    return {(t, e) for (t, e), d in dones.items() if t in kept and not d}


def _decode(sample: dict[str, torch.Tensor]) -> Counter[tuple[int, int]]:
    """How often each (step, world) row was drawn."""
    rows, counts = torch.unique(sample["obs/state"][:, :2].long(), dim=0, return_counts=True)
    return Counter({(int(t), int(e)): int(c) for (t, e), c in zip(rows.tolist(), counts.tolist(), strict=True)})


def test_sample_fields_and_successor_rows() -> None:
    buf = ReplayBuffer(6 * 3, 3, CPU)
    _fill(buf, 5, done_fn=lambda t, e: (t, e) == (2, 1))
    s = buf.sample(500, generator=torch.Generator().manual_seed(0), next_keys=("obs/state", "action"))
    assert set(s) == {"obs/state", "action", "id", "next/obs/state", "next/action"}
    t, e = s["obs/state"][:, 0], s["obs/state"][:, 1]
    # Every field of a sample comes from the same row.
    torch.testing.assert_close(s["obs/state"][:, 2], t + e / 100)
    torch.testing.assert_close(s["action"][:, 0], -t)
    assert torch.equal(s["id"], (1000 * t + e).long())
    # next/<k> is the same world's value at the following step.
    torch.testing.assert_close(s["next/obs/state"][:, 0], t + 1)
    torch.testing.assert_close(s["next/obs/state"][:, 1], e)
    torch.testing.assert_close(s["next/obs/state"][:, 2], t + 1 + e / 100)
    torch.testing.assert_close(s["next/action"][:, 0], -(t + 1))
    assert s["obs/state"].dtype == s["next/obs/state"].dtype == torch.float32


def test_next_of_an_integer_field_keeps_its_dtype_and_value() -> None:
    """next/<k> must be the stored successor value, as <k> itself is: an int64 field stays int64 (exact)."""
    buf = ReplayBuffer(4 * 2, 2, CPU)
    big = 2**24 + 1  # not representable in float32
    for t in range(3):
        buf.add({"obs/state": torch.full((2, 1), float(t)), "id": torch.tensor([big + t, big + 10 + t])},
                torch.zeros(2, dtype=torch.bool))
    s = buf.sample(64, generator=torch.Generator().manual_seed(1), next_keys=("id",))
    assert s["id"].dtype == torch.int64
    assert s["next/id"].dtype == torch.int64
    assert torch.equal(s["next/id"], s["id"] + 1)


def test_newest_row_and_episode_ends_are_never_sampled() -> None:
    num_envs, slots, steps = 4, 12, 12

    def done_fn(t: int, e: int) -> bool:
        return (t * 7 + e * 3) % 8 == 0  # 1 row in 8

    buf = ReplayBuffer(slots * num_envs, num_envs, CPU)
    dones = _fill(buf, steps, done_fn)
    assert any(dones.values())
    valid = _valid(dones, steps, slots)
    drawn = set()
    for seed in range(3):
        drawn |= set(_decode(buf.sample(3000, generator=torch.Generator().manual_seed(seed))))
    assert drawn == valid  # nothing else, and every valid transition does come up
    assert all(t != steps - 1 for t, _ in drawn)


def test_episode_ends_are_never_sampled_when_they_are_dense() -> None:
    """Half of all rows end an episode (short episodes, or a small buffer): still none may be drawn, since the
    next row of an ended episode is a reset, not its successor."""
    num_envs, slots = 2, 10
    buf = ReplayBuffer(slots * num_envs, num_envs, CPU)
    dones = _fill(buf, slots, done_fn=lambda t, e: (t + e) % 2 == 0)
    valid = _valid(dones, slots, slots)
    drawn = _decode(buf.sample(20_000, generator=torch.Generator().manual_seed(0)))
    bad = {row: c for row, c in drawn.items() if row not in valid}
    assert not bad, f"sampled {sum(bad.values())} of 20000 transitions whose episode ended: {bad}"


@pytest.mark.parametrize("steps", [7, 23])  # before and after the ring wrapped around (slots = 10)
def test_sampling_is_uniform_over_valid_transitions(steps: int) -> None:
    num_envs, slots = 3, 10
    buf = ReplayBuffer(slots * num_envs, num_envs, CPU)
    dones = _fill(buf, steps, done_fn=lambda t, e: (t, e) in {(3, 0), (5, 2), (16, 1), (20, 0)})
    valid = sorted(_valid(dones, steps, slots))
    n = 24_000
    counts = _decode(buf.sample(n, generator=torch.Generator().manual_seed(steps)))
    assert set(counts) == set(valid)
    observed = [counts[row] for row in valid]
    expected = n / len(valid)
    # Pearson's χ² with k − 1 degrees of freedom: mean k − 1, sd √(2(k − 1)); 4 sd is p ≈ 1e-3.
    chi2 = sum((c - expected) ** 2 / expected for c in observed)
    dof = len(valid) - 1
    assert chi2 < dof + 4 * (2 * dof) ** 0.5, chi2
    assert max(abs(c - expected) for c in observed) < 5 * expected**0.5


def test_wrap_around_overwrites_the_oldest() -> None:
    num_envs, slots = 2, 4
    buf = ReplayBuffer(slots * num_envs + 1, num_envs, CPU)  # a partial vector step of capacity is dropped
    assert buf.capacity == 8
    _fill(buf, 3)
    assert len(buf) == 6
    _fill(buf, 7, start=3)  # steps 0..9 in 4 slots: 6..9 remain
    assert len(buf) == buf.capacity == 8
    assert sorted(buf.fields["obs/state"][:, 0, 0].tolist()) == [6.0, 7.0, 8.0, 9.0]
    s = buf.sample(3000, generator=torch.Generator().manual_seed(2), next_keys=("obs/state",))
    assert set(_decode(s)) == {(t, e) for t in (6, 7, 8) for e in (0, 1)}
    torch.testing.assert_close(s["next/obs/state"][:, 0], s["obs/state"][:, 0] + 1)


def test_capacity_and_too_early_sampling_errors() -> None:
    with pytest.raises(ValueError):
        ReplayBuffer(7, 4, CPU)
    with pytest.raises(ValueError):
        ReplayBuffer(1, 1, CPU)
    buf = ReplayBuffer(8, 4, CPU)  # exactly two vector steps is allowed
    assert buf.slots == 2
    g = torch.Generator().manual_seed(0)
    _fill(buf, 1)
    with pytest.raises(ValueError):
        buf.sample(4, generator=g)
    _fill(buf, 1, start=1)
    assert set(_decode(buf.sample(100, generator=g))) == {(0, e) for e in range(4)}


def test_bfloat16_storage_rounds_and_returns_float32() -> None:
    num_envs = 2
    buf = ReplayBuffer(3 * num_envs, num_envs, CPU, dtype=torch.bfloat16)
    values = torch.tensor([[1.0 + 2**-7, 3.14159], [1.0 + 2**-9, -100.3]])  # per world
    rounded = torch.tensor([[1.0078125, 3.140625], [1.0, -100.5]])  # bf16 keeps 8 significant bits
    for t in range(3):
        step = {"x": torch.cat([values, torch.full((num_envs, 1), float(t))], dim=1),
                "id": 2**40 + 10 * t + torch.arange(num_envs)}
        buf.add(step, torch.zeros(num_envs, dtype=torch.bool))
    assert buf.fields["x"].dtype == torch.bfloat16
    assert buf.fields["id"].dtype == torch.int64  # integer fields are stored as they are
    s = buf.sample(200, generator=torch.Generator().manual_seed(3), next_keys=("x",))
    assert s["x"].dtype == s["next/x"].dtype == torch.float32
    assert s["id"].dtype == torch.int64
    world, t = (s["id"] - 2**40) % 10, (s["id"] - 2**40) // 10
    assert set(world.tolist()) == {0, 1} and set(t.tolist()) == {0, 1}
    assert torch.equal(s["x"][:, :2], rounded[world])
    assert torch.equal(s["x"][:, :2], values[world].to(torch.bfloat16).float())
    assert torch.equal(s["x"][:, 2], t.float())
    assert torch.equal(s["next/x"][:, :2], rounded[world])
    assert torch.equal(s["next/x"][:, 2], t.float() + 1)


def _draws(buf: ReplayBuffer, seed: int) -> dict[str, torch.Tensor]:
    return buf.sample(256, generator=torch.Generator().manual_seed(seed), next_keys=("obs/state",))


def _assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_state_round_trip_reproduces_samples(dtype: torch.dtype, tmp_path: Path) -> None:
    def done_fn(t: int, e: int) -> bool:
        return (t + 2 * e) % 5 == 0

    src = ReplayBuffer(6 * 3, 3, CPU, dtype=dtype)
    _fill(src, 9, done_fn)  # wrapped: cursor is not 0
    direct = ReplayBuffer(6 * 3, 3, CPU, dtype=dtype)
    direct.load_state_dict(src.state_dict())
    save_state(tmp_path / "replay", src.state_dict())
    via_file = ReplayBuffer(6 * 3, 3, CPU, dtype=dtype)
    via_file.load_state_dict(load_state(tmp_path / "replay", CPU))
    for buf in (direct, via_file):
        assert (buf.cursor, buf.filled, len(buf)) == (src.cursor, src.filled, len(src))
        _assert_same(_draws(src, 11), _draws(buf, 11))
    # And they continue identically: the ring position came with the state.
    for buf in (src, direct, via_file):
        _fill(buf, 2, done_fn, start=9)
    _assert_same(_draws(src, 12), _draws(direct, 12))
    _assert_same(_draws(src, 12), _draws(via_file, 12))


def test_loaded_buffer_does_not_share_storage_with_its_source() -> None:
    """After load_state_dict, adding to the loaded buffer must not change the buffer (or state) it came from."""
    src = ReplayBuffer(4 * 2, 2, CPU)
    _fill(src, 4)
    before = _draws(src, 5)
    dst = ReplayBuffer(4 * 2, 2, CPU)
    dst.load_state_dict(src.state_dict())
    _fill(dst, 2, start=100)
    _assert_same(before, _draws(src, 5))


def test_load_state_with_another_shape_names_num_envs() -> None:
    src = ReplayBuffer(6 * 3, 3, CPU)
    _fill(src, 3)
    for other in (ReplayBuffer(6 * 4, 4, CPU), ReplayBuffer(5 * 3, 3, CPU)):
        with pytest.raises(ValueError, match="--num-envs"):
            other.load_state_dict(src.state_dict())


def test_capacity_in_bytes_is_sized_from_the_first_step_and_survives_a_state_round_trip(tmp_path: Path) -> None:
    """_step has 3 + 1 float32 values and one int64 per transition, plus the done flag: 4·4 + 8 + 1 = 25 bytes."""
    num_envs = 4
    buf = ReplayBuffer(None, num_envs, CPU, max_bytes=25 * num_envs * 10 + 99)  # 10 vector steps and change
    _fill(buf, 12)
    assert buf.slots == 10 and buf.capacity == 40 and len(buf) == 40
    assert buf.nbytes == 25 * 40
    save_state(tmp_path / "replay", buf.state_dict())
    fresh = ReplayBuffer(None, num_envs, CPU, max_bytes=25 * num_envs * 10 + 99)
    fresh.load_state_dict(load_state(tmp_path / "replay"))
    a = buf.sample(64, generator=torch.Generator().manual_seed(3))
    b = fresh.sample(64, generator=torch.Generator().manual_seed(3))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_byte_budget_below_two_vector_steps_names_the_setting() -> None:
    buf = ReplayBuffer(None, 4, CPU, max_bytes=100)
    with pytest.raises(ValueError, match=r"train\.buffer_gb"):
        _fill(buf, 1)
    with pytest.raises(ValueError, match="either in transitions or in bytes"):
        ReplayBuffer(8, 4, CPU, max_bytes=100)


def test_a_buffer_that_has_not_wrapped_saves_only_its_written_rows(tmp_path: Path) -> None:
    """A checkpoint early in a large buffer holds what was collected, and the resumed buffer samples and
    continues exactly as the original (the capacity comes back from the state's `slots`)."""
    def done_fn(t: int, e: int) -> bool:
        return (t + e) % 4 == 0

    src = ReplayBuffer(100 * 3, 3, CPU)
    _fill(src, 7, done_fn)
    state = src.state_dict()
    assert state["done"].shape == (7, 3) and all(v.shape[0] == 7 for v in state["fields"].values())
    save_state(tmp_path / "replay", state)
    full_bytes = 100 * 3 * 4 * 4
    assert (tmp_path / "replay.safetensors").stat().st_size < full_bytes / 5
    resumed = ReplayBuffer(100 * 3, 3, CPU)
    resumed.load_state_dict(load_state(tmp_path / "replay", CPU))
    assert (resumed.slots, resumed.cursor, resumed.filled) == (100, 7, 7)
    _assert_same(_draws(src, 3), _draws(resumed, 3))
    for buf in (src, resumed):
        _fill(buf, 5, done_fn, start=7)
    _assert_same(_draws(src, 4), _draws(resumed, 4))
    with pytest.raises(ValueError, match="buffer size"):
        ReplayBuffer(50 * 3, 3, CPU).load_state_dict(src.state_dict())
