"""Trajectory replay on the training device.

Transitions are stored as they come, one row per vector step (time slot × world), so each world's history is
a contiguous trajectory: the next observation of slot t is the observation of slot t + 1, and windows of
consecutive steps can be read for algorithms that want them. Only observations are stored once, which
halves the memory of an (obs, next obs) layout.

Sampling is uniform over *transitions* (the reference chose a trajectory segment first, which over-samples
short segments). A transition whose episode ended at that step has no stored successor (the next row is the
reset state), so it is excluded; so is the newest row, whose successor is not stored yet. The sampleable rows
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
                 dtype: torch.dtype = torch.float32, max_bytes: int | None = None):
        """`capacity` in transitions, or (capacity None) `max_bytes`: as many transitions as fit, which is known
        once the first step shows the fields' widths."""
        if (capacity is None) == (max_bytes is None):
            raise ValueError("give the replay capacity either in transitions or in bytes, not both")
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

    @property
    def capacity(self) -> int:
        return self.slots * self.num_envs

    @property
    def nbytes(self) -> int:
        """The memory the stored fields and episode ends take."""
        return sum(b.numel() * b.element_size() for b in self.fields.values()) + self.done.numel()

    def __len__(self) -> int:
        return self.filled * self.num_envs

    def _allocate(self, example: Mapping[str, torch.Tensor]) -> None:
        """Storage for fields shaped like `example` (one vector step), sized from max_bytes if asked."""
        dtypes = {k: self.dtype if v.is_floating_point() else v.dtype for k, v in example.items()}
        if self.max_bytes is not None:
            row = 1 + sum(v[0].numel() * torch.empty((), dtype=dtypes[k]).element_size() for k, v in example.items())
            self.slots = self.max_bytes // (row * self.num_envs)
            if self.slots < 2:
                raise ValueError(f"train.buffer_gb = {self.max_bytes / 2**30:.3g} GiB holds {self.slots} vector steps "
                                 f"of {self.num_envs} worlds ({row} bytes per transition); raise it to at least "
                                 f"{2 * row * self.num_envs / 2**30:.3g} GiB")
            self.done = torch.zeros(self.slots, self.num_envs, dtype=torch.bool, device=self.device)
        self.fields = {k: torch.zeros(self.slots, *v.shape, dtype=dtypes[k], device=self.device)
                       for k, v in example.items()}

    def add(self, step: Mapping[str, torch.Tensor], done: torch.Tensor) -> None:
        """One vector step: `step` maps flat names (e.g. "obs/state", "action", "z") to (num_envs, ...)
        tensors; `done` marks worlds whose episode ended with this transition."""
        if not self.fields:
            self._allocate(step)
        for k, buf in self.fields.items():
            buf[self.cursor] = step[k]
        self.done[self.cursor] = done
        self.cursor = (self.cursor + 1) % self.slots
        self.filled = min(self.filled + 1, self.slots)
        self._valid_cdf = None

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
        out |= {f"next/{k}": _read(self.fields[k], nxt, e) for k in next_keys}
        if future_keys:
            offset = self._future_offsets(t, e, future_mean, generator)
            later = (t + offset) % self.slots
            out |= {f"future/{k}": _read(self.fields[k], later, e) for k in future_keys}
            out["future_offset"] = offset
        return out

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
        """n (slot, world) pairs uniformly over the sampleable rows: stored, not the newest, not an episode end."""
        if self._valid_cdf is None:
            valid = ~self.done
            valid[(self.cursor - 1) % self.slots] = False  # the newest row has no successor yet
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
        return {"fields": dict(self.fields), "done": self.done, "cursor": self.cursor, "filled": self.filled}

    def load_state_dict(self, state: dict) -> None:
        if not self.fields and self.max_bytes is not None:
            self._allocate({k: v[0] for k, v in state["fields"].items()})
        if state["done"].shape != self.done.shape:
            raise ValueError(f"replay state has shape {tuple(state['done'].shape)} (slots, worlds), this buffer "
                             f"{tuple(self.done.shape)}: resume with the run's buffer size and --num-envs")
        self.fields = {k: v.to(self.device, self.dtype if v.is_floating_point() else v.dtype, copy=True)
                       for k, v in state["fields"].items()}
        self.done.copy_(state["done"])
        self.cursor, self.filled = int(state["cursor"]), int(state["filled"])
        self._valid_cdf = None


def _read(buf: torch.Tensor, t: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Rows as float32 (whatever the storage precision); integer and boolean fields keep their dtype."""
    rows = buf[t, e]
    return rows.float() if rows.is_floating_point() else rows
