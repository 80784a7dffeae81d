"""Named Adam optimizers of an agent, stepped together on one loss (e.g. F and B on the FB loss).

Every gradient step of every agent goes through `Optimizers.step`, so data-parallel training averages the
gradients here: `ufo_core.train.distributed` installs a process-wide reducer (a process is one rank, as
torch.distributed's default group is process-wide), called after backward and before clipping with the
gradients of the groups being stepped. Without one (a single process) nothing changes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import torch
from torch import Tensor, nn

GradientReducer = Callable[[Sequence[Tensor]], None]
_reducer: GradientReducer | None = None


def set_gradient_reducer(reducer: GradientReducer | None) -> None:
    """Install (or remove, None) the function that averages gradients in place across ranks."""
    global _reducer
    _reducer = reducer


class Optimizers:
    def __init__(self, groups: dict[str, tuple[Iterable[nn.Parameter], float]], *, clip_grad_norm: float = 0.0):
        """`groups`: name → (parameters, learning rate); `clip_grad_norm` > 0 clips each group's gradient."""
        self.optimizers = {name: _adam(list(params), lr) for name, (params, lr) in groups.items()}
        self.clip_grad_norm = clip_grad_norm

    def step(self, names: list[str], loss: Tensor) -> None:
        opts = [self.optimizers[k] for k in names]
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        if _reducer is not None:
            grads = {id(p): p.grad for opt in opts for group in opt.param_groups for p in group["params"]
                     if p.grad is not None}
            _reducer(list(grads.values()))
        for opt in opts:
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
    """Adam; on CUDA the fused kernel (one launch per step for all of a group's tensors, same update rule)."""
    return torch.optim.Adam(params, lr=lr, fused=bool(params) and all(p.is_cuda for p in params))
