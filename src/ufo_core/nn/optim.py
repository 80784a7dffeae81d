"""Named Adam optimizers of an agent, stepped together on one loss (e.g. F and B on the FB loss).

Every gradient step of every agent goes through `Optimizers.step`, so data-parallel training averages the
gradients here: `ufo_core.train.distributed` installs a process-wide reducer (a process is one rank, as
torch.distributed's default group is process-wide), entered around the backward pass with the parameters of
the groups being stepped, so that it can reduce gradients while backward still runs; when it is left, before
clipping, the gradients are the mean over ranks. Without one (a single process) nothing changes.

Backward computes the gradients of the stepped groups' parameters only: an actor loss flows through the critics
to reach the actor, but the critics' weight gradients (a third of their backward FLOPs) are never needed.
On CUDA the optimizers are fused and capturable (their step counters live on the device), so that a whole
update can be recorded in a CUDA graph (`ufo_core.agents.cuda_graph`).

Each step's backward and Adam run inside profiler ranges ("ufo/backward:<groups>", "ufo/adam:<group>"): they
cost nothing without a profiler, and with one they let `benchmarks/learner_profile.py` attribute every kernel of
an update to the loss it belongs to (the kernels launched between two steps are the next loss's forward).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from contextlib import AbstractContextManager, nullcontext
from typing import Protocol

import torch
from torch import Tensor, nn
from torch.profiler import record_function


class GradientReducer(Protocol):
    def __call__(self, params: Sequence[nn.Parameter]) -> AbstractContextManager[None]:
        """A context entered just before `loss.backward(inputs=params)` and left after it, so that it can
        reduce gradients while backward runs. When backward returns, on leaving, every parameter of `params`
        holds the mean gradient over ranks (None where no rank computed one); when backward raises, it only
        cleans up. `params` is the same list, in the same order, on every rank."""
        ...


_reducer: GradientReducer | None = None


def set_gradient_reducer(reducer: GradientReducer | None) -> None:
    """Install (or remove, None) the reducer that averages gradients across ranks."""
    global _reducer
    _reducer = reducer


class Optimizers:
    def __init__(self, groups: dict[str, tuple[Iterable[nn.Parameter], float]], *, clip_grad_norm: float = 0.0):
        """`groups`: name → (parameters, learning rate); `clip_grad_norm` > 0 clips each group's gradient."""
        self.optimizers = {name: _adam(list(params), lr) for name, (params, lr) in groups.items()}
        self.clip_grad_norm = clip_grad_norm

    def step(self, names: list[str], loss: Tensor) -> None:
        opts = [self.optimizers[k] for k in names]
        params = [p for opt in opts for group in opt.param_groups for p in group["params"]]
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        with record_function(f"ufo/backward:{'+'.join(names)}"), \
                nullcontext() if _reducer is None else _reducer(params):
            loss.backward(inputs=params)
        for name, opt in zip(names, opts, strict=True):
            with record_function(f"ufo/adam:{name}"):
                if self.clip_grad_norm > 0:
                    params = [p for group in opt.param_groups for p in group["params"]]
                    torch.nn.utils.clip_grad_norm_(params, self.clip_grad_norm)
                opt.step()

    def state_dict(self) -> dict:
        return {k: o.state_dict() for k, o in self.optimizers.items()}

    def load_state_dict(self, state: dict) -> None:
        for k, o in self.optimizers.items():
            o.load_state_dict(state[k])


def _adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam; on CUDA the fused, capturable kernel (one launch per step for all of a group's tensors, the same
    update rule, no host-side step counter)."""
    cuda = bool(params) and all(p.is_cuda for p in params)
    return torch.optim.Adam(params, lr=lr, fused=cuda, capturable=cuda)
