"""Terminated transitions in the replay buffer: with a terminal store, a row that terminated is sampled with its
final observation as successor (next and future), rows that were only truncated stay excluded, and the store's
ring forgets its oldest entries (and the rows overwritten in the main ring) without leaving a stale link. Every
stored value encodes its (step, world), and a final observation encodes it negated, so each draw is checked
against independent truth."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ufo_core.train.replay import ReplayBuffer
from ufo_core.train.state_io import load_state, save_state

CPU = torch.device("cpu")
WORLDS = 3


def _obs(t: int) -> torch.Tensor:
    e = torch.arange(WORLDS, dtype=torch.float32)
    return torch.stack([torch.full_like(e, float(t)), e], dim=-1)


def _fill(buf: ReplayBuffer, steps: int, ends: dict[tuple[int, int], str], start: int = 0) -> None:
    """Steps start..start+steps−1; `ends[(t, e)]` is "terminated" or "truncated" for rows that end an episode.
    A terminated row's final observation is −(its own observation) − 1, which no stored row equals."""
    for t in range(start, start + steps):
        kind = [ends.get((t, e)) for e in range(WORLDS)]
        terminated = torch.tensor([k == "terminated" for k in kind])
        done = torch.tensor([k is not None for k in kind])
        step = {"obs/state": _obs(t), "action": torch.full((WORLDS, 1), float(t)), "terminated": terminated}
        final = {"obs/state": -_obs(t)[terminated] - 1}
        buf.add(step, done, final=final)


def _draw(buf: ReplayBuffer, n: int = 6000, **kw) -> dict[str, torch.Tensor]:
    return buf.sample(n, generator=torch.Generator().manual_seed(0), next_keys=("obs/state",), **kw)


def _rows(sample: dict[str, torch.Tensor]) -> set[tuple[int, int]]:
    return {(int(t), int(e)) for t, e in sample["obs/state"].long().tolist()}


def test_a_terminated_row_is_sampled_with_its_final_observation_and_a_truncated_one_is_not() -> None:
    buf = ReplayBuffer(8 * WORLDS, WORLDS, CPU, terminal_fraction=0.5)
    _fill(buf, 6, {(2, 1): "terminated", (3, 0): "truncated", (4, 2): "terminated"})
    s = _draw(buf, future_keys=("obs/state",), future_mean=3.0)
    rows = _rows(s)
    expected = {(t, e) for t in range(5) for e in range(WORLDS)} - {(3, 0)}  # not the newest step (5)
    assert rows == expected
    for i, (t, e) in enumerate(s["obs/state"].long().tolist()):
        if (t, e) in {(2, 1), (4, 2)}:
            assert s["terminated"][i]
            assert s["next/obs/state"][i].tolist() == [-t - 1, -e - 1]
            assert s["future/obs/state"][i].tolist() == [-t - 1, -e - 1] and s["future_offset"][i] == 1
        else:
            assert not s["terminated"][i]
            assert s["next/obs/state"][i].tolist() == [t + 1, e]


def test_the_newest_row_is_sampled_when_it_terminated() -> None:
    buf = ReplayBuffer(8 * WORLDS, WORLDS, CPU, terminal_fraction=0.5)
    _fill(buf, 4, {(3, 2): "terminated"})
    assert (3, 2) in _rows(_draw(buf)) and (3, 0) not in _rows(_draw(buf))


def test_a_full_terminal_store_forgets_its_oldest_rows_which_are_then_excluded() -> None:
    """Capacity 12 transitions, a quarter for terminals: 3 entries. Five terminations: the first two lose
    their final observations and must no longer be drawn; the last three keep theirs."""
    buf = ReplayBuffer(4 * WORLDS, WORLDS, CPU, terminal_fraction=0.25)
    _fill(buf, 4, {(0, 0): "terminated", (0, 2): "terminated", (1, 1): "terminated", (2, 0): "terminated",
                   (2, 2): "terminated"})
    s = _draw(buf)
    rows = _rows(s)
    assert {(0, 0), (0, 2)}.isdisjoint(rows) and {(1, 1), (2, 0), (2, 2)} <= rows
    for i, (t, e) in enumerate(s["obs/state"].long().tolist()):
        if (t, e) in {(1, 1), (2, 0), (2, 2)}:
            assert s["next/obs/state"][i].tolist() == [-t - 1, -e - 1]


def test_rows_overwritten_in_the_main_ring_release_their_terminal_entries() -> None:
    """4 slots: step 5 overwrites step 1's slot. Step 1's termination must not resurface as step 5's, and the
    entry it freed is reused by later terminations without unlinking them."""
    buf = ReplayBuffer(4 * WORLDS, WORLDS, CPU, terminal_fraction=0.5)
    _fill(buf, 7, {(1, 1): "terminated", (4, 0): "terminated", (6, 1): "terminated"})
    s = _draw(buf)
    rows = _rows(s)
    assert rows == {(t, e) for t in range(3, 7) for e in range(WORLDS)} - {(6, 0), (6, 2)}
    for i, (t, e) in enumerate(s["obs/state"].long().tolist()):
        terminal = (t, e) in {(4, 0), (6, 1)}
        assert bool(s["terminated"][i]) == terminal
        assert s["next/obs/state"][i].tolist() == ([-t - 1, -e - 1] if terminal else [t + 1, e])


def test_the_terminal_store_survives_a_state_round_trip(tmp_path: Path) -> None:
    buf = ReplayBuffer(6 * WORLDS, WORLDS, CPU, terminal_fraction=0.5)
    _fill(buf, 5, {(1, 0): "terminated", (3, 2): "terminated"})
    save_state(tmp_path / "replay", buf.state_dict())
    loaded = ReplayBuffer(6 * WORLDS, WORLDS, CPU, terminal_fraction=0.5)
    loaded.load_state_dict(load_state(tmp_path / "replay"))
    a, b = _draw(buf), _draw(loaded)
    assert all(torch.equal(a[k], b[k]) for k in a)
    _fill(buf, 2, {(5, 1): "terminated"}, start=5)  # and both go on alike
    _fill(loaded, 2, {(5, 1): "terminated"}, start=5)
    a, b = _draw(buf), _draw(loaded)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_terminations_without_a_terminal_store_are_refused() -> None:
    buf = ReplayBuffer(6 * WORLDS, WORLDS, CPU)
    with pytest.raises(ValueError, match="terminal_fraction"):
        _fill(buf, 2, {(1, 1): "terminated"})


def test_a_byte_budget_includes_the_terminal_store() -> None:
    plain = ReplayBuffer(None, WORLDS, CPU, max_bytes=100_000)
    with_store = ReplayBuffer(None, WORLDS, CPU, max_bytes=100_000, terminal_fraction=0.25)
    for buf in (plain, with_store):
        _fill(buf, 2, {})
        assert buf.nbytes <= 100_000
    assert with_store.capacity < plain.capacity and with_store.terminal_capacity == with_store.capacity // 4
