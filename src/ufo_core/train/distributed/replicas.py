"""The agent state every rank holds identically: broadcast at start, buffers averaged per update, fingerprinted
at every checkpoint."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from ufo_core.nn import optim
from ufo_core.train.distributed import DistributedError
from ufo_core.train.distributed.buckets import unique
from ufo_core.train.distributed.group import Distributed


class Replicas:
    """The part of an agent that every rank holds identically: the parameters and buffers of the modules
    and the states of the optimizers it keeps as attributes (the Agent protocol exposes nothing more, so
    they are found there). The rest of its state (random streams, latent buffers) is the rank's own."""

    def __init__(self, agent: Any, ctx: Distributed):
        self.agent, self.ctx = agent, ctx
        self.modules = unique(v for v in vars(agent).values() if isinstance(v, nn.Module))
        self.optimizers = unique(o for v in vars(agent).values() for o in _optimizers_of(v))
        self.float_buffers = unique(b for m in self.modules for b in m.buffers() if b.is_floating_point())
        if ctx.group and ctx.world_size > 1:
            self._check_coverage(agent)

    def _check_coverage(self, agent: Any) -> None:
        """Refuse an agent whose training would silently differ across ranks: a torch optimizer outside
        `Optimizers` (its gradients would not be averaged) or optimized parameters outside the modules found
        (they would not be broadcast)."""
        if any(isinstance(v, torch.optim.Optimizer) for v in vars(agent).values()):
            raise DistributedError(
                f"{type(agent).__name__} steps a torch optimizer of its own: data-parallel "
                "training averages gradients in ufo_core.nn.Optimizers; use it instead"
            )
        known = {id(p) for m in self.modules for p in m.parameters()}
        stray = [p for o in self.optimizers for g in o.param_groups for p in g["params"] if id(p) not in known]
        if stray:
            raise DistributedError(
                f"{type(agent).__name__} optimizes {len(stray)} parameter(s) outside the modules "
                "it holds as attributes, which rank 0 could not broadcast: keep every network "
                "in an nn.Module attribute of the agent"
            )

    def tensors(self) -> list[Tensor]:
        """Every replicated tensor, in an order that is the same on every rank."""
        out = [t for m in self.modules for t in m.state_dict().values()]
        for opt in self.optimizers:
            for group in opt.param_groups:
                for p in group["params"]:
                    out += [v for _, v in sorted(opt.state.get(p, {}).items()) if isinstance(v, Tensor)]
        return unique(out)

    def broadcast(self) -> None:
        self.ctx.broadcast_(self.tensors())

    def update(self, replay) -> dict[str, Tensor]:
        """`agent.update(replay)`, then every floating buffer set to its value before plus the ranks' mean change."""
        if not self.ctx.group or self.ctx.world_size == 1 or not self.float_buffers:
            return self.agent.update(replay)
        before = [b.detach().clone() for b in self.float_buffers]
        metrics = self.agent.update(replay)
        change = [b - b0 for b, b0 in zip(self.float_buffers, before, strict=True)]
        self.ctx.mean_(change)
        for b, b0, d in zip(self.float_buffers, before, change, strict=True):
            b.copy_(b0 + d)
        return metrics

    def private(self, state: dict[str, Any]) -> dict[str, Any]:
        """The top-level entries of `agent.state_dict()` that are this rank's own: those holding a tensor
        outside the replicated ones, or no tensor at all (numbers). An agent whose state_dict copies its
        tensors has everything classed as its own: its rank checkpoints get bigger, never wrong."""
        shared = {t.data_ptr() for t in self.tensors()}

        def own(tree: Any) -> bool:
            found = list(_tensors(tree))
            return not found or any(t.data_ptr() not in shared for t in found)

        return {k: v for k, v in state.items() if own(v)}

    def check(self) -> None:
        """Raise on every rank if any rank's replicated tensors differ from rank 0's in any bit."""
        if not self.ctx.group or self.ctx.world_size == 1:
            return
        prints = self.ctx.gather(fingerprint(self.tensors()))
        bad = [r for r, p in enumerate(prints) if not torch.equal(p, prints[0])]
        if bad:
            raise DistributedError(
                f"ranks {bad} hold different agent parameters than rank 0 (bitwise fingerprint); "
                "an update ran differently on some rank (e.g. a data-dependent set of gradients)"
            )


def fingerprint(tensors: Sequence[Tensor]) -> Tensor:
    """(2,) int64 sums of every tensor's raw bits and of their squares (wrapping): equal for bitwise-equal
    tensors, and different for any realistic divergence; computed on the tensors' device, in chunks."""
    acc = torch.zeros(2, dtype=torch.int64, device=tensors[0].device if tensors else "cpu")
    ints = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}
    for t in tensors:
        flat = t.detach().reshape(-1)
        if flat.dtype == torch.bool:
            flat = flat.to(torch.uint8)
        bits = flat.view(ints[flat.element_size()])
        for chunk in bits.split(2**24):
            c = chunk.to(device=acc.device, dtype=torch.int64)
            acc += torch.stack([c.sum(), (c * c).sum()])
    return acc


def _optimizers_of(value: Any) -> list[torch.optim.Optimizer]:
    if isinstance(value, torch.optim.Optimizer):
        return [value]
    if isinstance(value, optim.Optimizers):
        return list(value.optimizers.values())
    return []


def _tensors(tree: Any):
    if isinstance(tree, Tensor):
        yield tree
    elif isinstance(tree, dict):
        for v in tree.values():
            yield from _tensors(v)
    elif isinstance(tree, list | tuple):
        for v in tree:
            yield from _tensors(v)
