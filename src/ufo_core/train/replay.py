"""Trajectory replay on the training device.

Transitions are stored as they come, one row per vector step (time slot × world), so each world's history is
a contiguous trajectory: the next observation of slot t is the observation of slot t + 1, and windows of
consecutive steps can be read for algorithms that want them. Only observations are stored once, which
halves the memory of an (obs, next obs) layout.

Sampling is uniform over *transitions* (the reference chose a trajectory segment first, which over-samples
short segments). A transition whose episode ended at that step has no successor in the next row (that is the
reset state), so it is excluded, and so is the newest row, whose successor is not stored yet. Terminations are
the exception, because an agent can only learn that a fall ends everything from the terminated transitions
themselves: with `terminal_fraction` > 0 their final observations go to a side store of that fraction of the
capacity, and those rows are sampled with it as their next (and future) observation. When more terminal rows
are in the buffer than the side store holds, the oldest lose theirs and are excluded again. The sampleable rows
are counted once per added vector step (a cumulative sum), and every draw is an exact uniform pick among them
on the device, without a host synchronisation: the learner can queue many updates ahead of the GPU.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch

Tree = dict[str, torch.Tensor]
class ReplayBuffer:
    def __init__(self, capacity: int | None, num_envs: int, device: torch.device, *,
                 dtype: torch.dtype = torch.float32, max_bytes: int | None = None, terminal_fraction: float = 0.0):
        """`capacity` in transitions, or (capacity None) `max_bytes`: as many transitions as fit, which is known
        once the first step shows the fields' widths (the side store of terminal observations included)."""
        if (capacity is None) == (max_bytes is None):
            raise ValueError("give the replay capacity either in transitions or in bytes, not both")
        if not 0.0 <= terminal_fraction <= 1.0:
            raise ValueError(f"terminal_fraction is a fraction of the capacity in [0, 1], got {terminal_fraction}")
        if capacity is not None and capacity < 2 * num_envs:
            raise ValueError(f"replay capacity {capacity} must hold at least two vector steps of {num_envs} worlds")
        self.slots = capacity // num_envs if capacity is not None else 0  # 0 until sized from max_bytes
        self.max_bytes = max_bytes
        self.num_envs = num_envs
        self.device = device
        self.dtype = dtype
        self.fields: Tree = {}
        self.done = torch.zeros(self.slots, num_envs, dtype=torch.bool, device=device)
        self.cursor = 0  # next slot to write
        self.filled = 0  # slots written (≤ slots)
        self._valid_cdf: torch.Tensor | None = None  # cumulative count of sampleable rows (flat), per add
        self._valid_count = 0
        self.terminal_fraction = terminal_fraction
        # the side store: final observations of terminated transitions, a ring of `terminal_capacity` entries;
        # terminal_slot (per row) points into it or is -1, terminal_owner (per entry) is its row (flat) or -1
        self.terminal_fields: Tree = {}
        self.terminal_slot = torch.zeros(0, dtype=torch.long, device=device)
        self.terminal_owner = torch.zeros(0, dtype=torch.long, device=device)
        self.terminal_cursor = 0

    @property
    def capacity(self) -> int:
        return self.slots * self.num_envs

    @property
    def terminal_capacity(self) -> int:
        return int(self.capacity * self.terminal_fraction)

    @property
    def nbytes(self) -> int:
        """The memory the stored fields, episode ends and the terminal side store take."""
        tensors = [*self.fields.values(), *self.terminal_fields.values(), self.terminal_slot, self.terminal_owner]
        return sum(b.numel() * b.element_size() for b in tensors) + self.done.numel()

    def __len__(self) -> int:
        return self.filled * self.num_envs

    def _allocate(self, example: Mapping[str, torch.Tensor]) -> None:
        """Storage for fields shaped like `example` (one vector step), sized from max_bytes if asked."""
        dtypes = {k: self.dtype if v.is_floating_point() else v.dtype for k, v in example.items()}
        if self.max_bytes is not None:
            width = {k: v[0].numel() * torch.empty((), dtype=dtypes[k]).element_size() for k, v in example.items()}
            # with a terminal store, each row also has its entry index (8 bytes) and each entry its row (8 bytes)
            entry = sum(w for k, w in width.items() if k.startswith("obs/")) + 8
            row = math.ceil(1 + sum(width.values()) + (8 + self.terminal_fraction * entry if self.terminal_fraction
                                                       else 0))
            self.slots = self.max_bytes // (row * self.num_envs)
            if self.slots < 2:
                raise ValueError(f"train.buffer_gb = {self.max_bytes / 2**30:.3g} GiB holds {self.slots} vector steps "
                                 f"of {self.num_envs} worlds ({row} bytes per transition); raise it to at least "
                                 f"{2 * row * self.num_envs / 2**30:.3g} GiB")
            self.done = torch.zeros(self.slots, self.num_envs, dtype=torch.bool, device=self.device)
        self.fields = {k: torch.zeros(self.slots, *v.shape, dtype=dtypes[k], device=self.device)
                       for k, v in example.items()}
        if self.terminal_fraction:
            self._empty_terminal_store()

    def _empty_terminal_store(self) -> None:
        """A side store with no entries, shaped after the stored observation fields."""
        n = self.terminal_capacity
        self.terminal_fields = {k: torch.zeros(n, *v.shape[2:], dtype=v.dtype, device=self.device)
                                for k, v in self.fields.items() if k.startswith("obs/")}
        self.terminal_slot = torch.full(self.done.shape, -1, dtype=torch.long, device=self.device)
        self.terminal_owner = torch.full((n,), -1, dtype=torch.long, device=self.device)
        self.terminal_cursor = 0

    def add(self, step: Mapping[str, torch.Tensor], done: torch.Tensor, *,
            final: Mapping[str, torch.Tensor] | None = None) -> None:
        """One vector step: `step` maps flat names (e.g. "obs/state", "action", "z") to (num_envs, ...)
        tensors; `done` marks worlds whose episode ended with this transition. `final` holds the final
        observations ("obs/<k>", one row per world, in world order) of the worlds that `step["terminated"]`
        marks, which the side store keeps as their successors."""
        if not self.fields:
            self._allocate(step)
        for k, buf in self.fields.items():
            buf[self.cursor] = step[k]
        self.done[self.cursor] = done
        if self.terminal_fraction:
            self._forget_terminals(self.terminal_slot[self.cursor])  # the row's old entries, if any
            if final is not None:
                self._store_terminals(step["terminated"], final)
        elif final is not None and any(v.shape[0] for v in final.values()):
            raise ValueError("terminated transitions reached a replay buffer without a terminal store, so they "
                             "would never be learnt: build it with terminal_fraction > 0")
        self.cursor = (self.cursor + 1) % self.slots
        self.filled = min(self.filled + 1, self.slots)
        self._valid_cdf = None

    def _forget_terminals(self, entries: torch.Tensor) -> None:
        """Frees side-store entries (-1s ignored) and unlinks the rows that still point at them."""
        entries = entries[entries >= 0]
        owners = self.terminal_owner[entries]
        linked = owners >= 0
        owners, entries = owners[linked], entries[linked]
        slot_view = self.terminal_slot.view(-1)
        still = slot_view[owners] == entries
        slot_view[owners[still]] = -1
        self.terminal_owner[entries] = -1

    def _store_terminals(self, terminal: torch.Tensor, final: Mapping[str, torch.Tensor]) -> None:
        worlds = torch.nonzero(terminal.to(self.device)).flatten()
        n, cap = worlds.numel(), self.terminal_capacity
        if n == 0 or cap == 0:
            return
        if n > cap:  # more terminations in one step than the store holds: keep the last `cap`
            worlds, final = worlds[-cap:], {k: v[-cap:] for k, v in final.items()}
            n = cap
        entries = (self.terminal_cursor + torch.arange(n, device=self.device)) % cap
        self._forget_terminals(entries)  # the oldest entries make room
        for k, buf in self.terminal_fields.items():
            if k not in final:
                raise ValueError(f"final observations lack '{k}'; give every stored observation field")
            buf[entries] = final[k].to(self.device, buf.dtype)
        self.terminal_slot[self.cursor, worlds] = entries
        self.terminal_owner[entries] = self.cursor * self.num_envs + worlds
        self.terminal_cursor = (self.terminal_cursor + n) % cap

    def sample(self, n: int, *, generator: torch.Generator, next_keys: tuple[str, ...] = (),
               future_keys: tuple[str, ...] = (), future_mean: float = 10.0) -> Tree:
        """n transitions uniformly; also "next/<k>" (the following step's value) for each k in `next_keys`,
        and "future/<k>" for each k in `future_keys`: the value k ≥ 1 steps later in the same episode, k drawn
        from a geometric distribution with mean `future_mean` and cut at the episode's last stored step (so
        k = 1 is the next state). "future_offset" holds the k used."""
        if self.filled < 2:
            raise ValueError("the replay buffer needs at least two vector steps before sampling")
        t, e = self._draw(n, generator)
        nxt = (t + 1) % self.slots
        out = {k: _read(buf, t, e) for k, buf in self.fields.items()}
        entry = self.terminal_slot[t, e] if self.terminal_fraction else None
        out |= {f"next/{k}": self._successor(k, _read(self.fields[k], nxt, e), entry) for k in next_keys}
        if future_keys:
            offset = self._future_offsets(t, e, future_mean, generator)
            later = (t + offset) % self.slots
            out |= {f"future/{k}": self._successor(k, _read(self.fields[k], later, e), entry) for k in future_keys}
            out["future_offset"] = offset if entry is None else torch.where(entry >= 0, 1, offset)
        return out

    def _successor(self, key: str, stored: torch.Tensor, entry: torch.Tensor | None) -> torch.Tensor:
        """`stored` (the next or a later row), or the final observation where the sampled row terminated: a
        terminated episode has nothing after its final observation."""
        if entry is None:
            return stored
        if key not in self.terminal_fields:
            raise ValueError(f"'{key}' of a terminated transition's successor is not stored; only observations are")
        final = _read(self.terminal_fields[key], entry.clamp_min(0))
        mask = (entry >= 0).view(-1, *([1] * (stored.dim() - 1)))
        return torch.where(mask, final, stored)

    def _future_offsets(self, t: torch.Tensor, e: torch.Tensor, mean: float, generator) -> torch.Tensor:
        if mean < 1:
            raise ValueError(f"future_mean must be ≥ 1 (k = 1 is the next state), got {mean}")
        p = 1.0 / mean  # P(k) = p(1−p)^(k−1), k ≥ 1
        u = torch.rand(t.shape, generator=generator, device=self.device).clamp_min(1e-12)
        k = 1 + torch.floor(torch.log(u) / math.log1p(-p)).long() if p < 1 else torch.ones_like(t)
        horizon = min(self.filled - 1, max(1, math.ceil(8 * mean)))
        steps = torch.arange(1, horizon + 1, device=self.device)
        rows = (t[:, None] + steps) % self.slots
        age = (self.cursor - 1 - t) % self.slots  # steps from t to the newest row
        # the episode's last stored step after t: the first later row that ends it, or the newest row
        ends = self.done[rows, e[:, None]] | (steps[None] >= age[:, None])
        last = torch.where(ends.any(1), ends.float().argmax(1) + 1, torch.full_like(t, horizon))
        return torch.minimum(k, last)

    def _draw(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """n (slot, world) pairs uniformly over the sampleable rows: stored, and with a successor (not the newest
        row, not an episode end, unless the row terminated and the side store has its final observation)."""
        if self._valid_cdf is None:
            valid = ~self.done
            valid[(self.cursor - 1) % self.slots] = False  # the newest row has no successor yet
            if self.terminal_fraction:
                valid |= self.terminal_slot >= 0
            if self.filled < self.slots:
                valid[self.filled:] = False
            self._valid_cdf = valid.flatten().cumsum(0)
            self._valid_count = int(self._valid_cdf[-1])
        if self._valid_count == 0:
            raise ValueError("every stored transition ends an episode: nothing with a successor to sample")
        rank = torch.randint(1, self._valid_count + 1, (n,), generator=generator, device=self.device)
        flat = torch.searchsorted(self._valid_cdf, rank)  # the rank-th sampleable row
        return flat // self.num_envs, flat % self.num_envs

    def state_dict(self) -> dict:
        """The stored rows; until the ring has wrapped, only the rows written so far (a run checkpointed early
        in a large buffer writes what it collected, not the empty capacity: a 5.12 M-transition G1 buffer is
        23 GiB in float32). `slots` records the capacity, so a resume refuses another buffer size."""
        rows = slice(None) if self.filled == self.slots else slice(0, self.filled)
        state = {"fields": {k: v[rows] for k, v in self.fields.items()}, "done": self.done[rows],
                 "cursor": self.cursor, "filled": self.filled, "slots": self.slots}
        if self.terminal_fraction:
            state["terminal"] = {"fields": dict(self.terminal_fields), "slot": self.terminal_slot[rows],
                                 "owner": self.terminal_owner, "cursor": self.terminal_cursor}
        return state

    def load_state_dict(self, state: dict) -> None:
        saved_slots = int(state.get("slots", state["done"].shape[0]))  # checkpoints before 2026-12-23: full rows
        if not self.fields and self.max_bytes is not None:
            self._allocate({k: v[0] for k, v in state["fields"].items()})
        if (saved_slots, state["done"].shape[1]) != tuple(self.done.shape):
            raise ValueError(f"replay state has shape {(saved_slots, state['done'].shape[1])} (slots, worlds), this "
                             f"buffer {tuple(self.done.shape)}: resume with the run's buffer size and --num-envs")
        rows = int(state["done"].shape[0])
        if not self.fields:
            self._allocate({k: v[0] for k, v in state["fields"].items()})
        for k, buf in self.fields.items():
            buf[:rows] = state["fields"][k].to(self.device, buf.dtype)
            buf[rows:] = 0
        self.done.zero_()
        self.done[:rows] = state["done"].to(self.device)
        self.cursor, self.filled = int(state["cursor"]), int(state["filled"])
        if self.terminal_fraction:
            self._load_terminals(state.get("terminal"), rows)
        self._valid_cdf = None

    def _load_terminals(self, state: dict | None, rows: int) -> None:
        """The side store from a checkpoint (row links for the first `rows` slots, the ones saved); an empty one
        for a checkpoint saved without (its terminated rows then stay excluded, as they were when saved)."""
        n = self.terminal_capacity
        if state is None:
            self._empty_terminal_store()
            return
        if state["owner"].shape != (n,):
            raise ValueError(f"the replay state's terminal store holds {state['owner'].shape[0]} observations, this "
                             f"buffer's {n}: resume with the run's buffer size and --num-envs")
        self.terminal_fields = {k: v.to(self.device, self.fields[k].dtype, copy=True)
                                for k, v in state["fields"].items()}
        self.terminal_slot = torch.full(self.done.shape, -1, dtype=torch.long, device=self.device)
        self.terminal_slot[:rows] = state["slot"].to(self.device, torch.long)
        self.terminal_owner = state["owner"].to(self.device, torch.long, copy=True)
        self.terminal_cursor = int(state["cursor"])


def _read(buf: torch.Tensor, *index: torch.Tensor) -> torch.Tensor:
    """Rows as float32 (whatever the storage precision); integer and boolean fields keep their dtype."""
    rows = buf[index]
    return rows.float() if rows.is_floating_point() else rows
