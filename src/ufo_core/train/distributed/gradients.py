"""Gradient averaging over ranks, overlapped with backward (the reducer `Optimizers.step` enters)."""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from itertools import accumulate
from typing import TYPE_CHECKING

import torch
import torch.distributed as dist
from torch import nn

from ufo_core.train.distributed import DistributedError
from ufo_core.train.distributed.buckets import buckets, unique

if TYPE_CHECKING:
    from ufo_core.train.distributed.group import Distributed

#: elements per gradient bucket (32 MiB of float32, DDP's order of size): large enough that a collective runs
#: near the link's bandwidth, small enough that the buckets of the last layers are reduced while backward is
#: still computing the first layers' gradients
GRADIENT_BUCKET_ELEMENTS = 2**23


class GradientAverager:
    """The reducer that `Optimizers.step` enters around `loss.backward(inputs=params)`: on leaving, every
    parameter holds the mean gradient over ranks. Overlap, as torch DDP does it: the stepped parameters are
    split into buckets of at most `bucket_elements` per dtype, in reverse order (backward produces the last
    layers' gradients first), and each bucket's all_reduce is launched asynchronously as soon as backward has
    accumulated all its gradients, while backward goes on with earlier layers.

    Every rank issues the same collectives in the same order, whatever gradients its backward produced: the
    buckets follow from the parameters being stepped only, and they are launched strictly in bucket order (a
    bucket ready early waits for the ones before it). A bucket with a parameter that this backward did not
    reach is launched when backward returns, its missing gradients as zeros. Each bucket also carries one
    slot per parameter that says which ranks had its gradient: a parameter that got one on any rank gets the
    mean on every rank (missing ones count as zero, as in DDP), one that got none keeps `grad = None` (Adam
    skips it, as in one process). The averaged gradients are views into the buckets (no copy back).

    The hooks live for one `step` call, so they never fire for another step's parameters nor for a backward
    outside `Optimizers.step`. `overlap=False` launches every bucket after backward returns: the same
    buckets and the same collectives, so the same bits (tested); it is the reference for measuring overlap."""

    def __init__(self, ctx: Distributed, *, bucket_elements: int = GRADIENT_BUCKET_ELEMENTS, overlap: bool = True):
        self.ctx, self.bucket_elements, self.overlap = ctx, bucket_elements, overlap
        #: buckets reduced so far, and how many of them were launched before their backward returned
        self.buckets_reduced = 0
        self.buckets_overlapped = 0

    @contextmanager
    def __call__(self, params: Sequence[nn.Parameter]) -> Iterator[None]:
        reduction = _GradientReduction(self.ctx, unique(params)[::-1], self.bucket_elements)
        hooks = (
            [
                p.register_post_accumulate_grad_hook(partial(reduction.ready, b, i))
                for b, bucket in enumerate(reduction.buckets)
                for i, p in enumerate(bucket)
            ]
            if self.overlap
            else []
        )
        try:
            yield
        finally:
            for hook in hooks:
                hook.remove()
        self.buckets_overlapped += reduction.launched
        self.buckets_reduced += len(reduction.buckets)
        reduction.finish()


class _GradientReduction:
    """The bucketed all_reduce of one backward pass (see GradientAverager)."""

    def __init__(self, ctx: Distributed, params: list[nn.Parameter], bucket_elements: int):
        self.ctx = ctx
        self.buckets = buckets(params, bucket_elements)
        self.offsets = [list(accumulate((p.numel() for p in bucket), initial=0)) for bucket in self.buckets]
        # each bucket: its gradients, then one presence slot per parameter
        self.flats = [
            torch.empty(o[-1] + len(b), dtype=b[0].dtype, device=ctx.device)
            for o, b in zip(self.offsets, self.buckets, strict=True)
        ]
        self.packed = [[False] * len(b) for b in self.buckets]
        self.waiting = [len(b) for b in self.buckets]  # gradients each bucket still waits for
        self.launched = 0  # buckets [0, launched) have their all_reduce in flight
        self.works: list[tuple[dist.Work, float]] = []

    def ready(self, b: int, i: int, param: nn.Parameter) -> None:
        """Post-accumulate-grad hook: `param` (bucket b, slot i) has its gradient of this backward."""
        if self.packed[b][i]:
            raise DistributedError(
                f"a parameter of shape {tuple(param.shape)} received its gradient twice in one "
                "backward pass (reentrant backward?); data-parallel training reduces each "
                "gradient once, when it is accumulated"
            )
        self._pack(b, i)
        self.waiting[b] -= 1
        while self.launched < len(self.buckets) and self.waiting[self.launched] == 0:
            self._launch()

    def _pack(self, b: int, i: int) -> None:
        param, flat, (start, end) = self.buckets[b][i], self.flats[b], self.offsets[b][i : i + 2]
        if param.grad is None:
            flat[start:end].zero_()
            flat[self.offsets[b][-1] + i].fill_(0)
        else:
            flat[start:end].copy_(param.grad.reshape(-1))
        self.packed[b][i] = True

    def _launch(self) -> None:
        b, flat = self.launched, self.flats[self.launched]
        flat[self.offsets[b][-1] :].fill_(1)  # every gradient present; _pack zeroes the slot of a missing one
        for i, done in enumerate(self.packed[b]):
            if not done:
                self._pack(b, i)
        self.works.append((dist.all_reduce(flat, async_op=True), time.monotonic()))
        self.launched += 1

    def finish(self) -> None:
        """After backward: launch the buckets still waiting (in order), then give each parameter its mean."""
        while self.launched < len(self.buckets):
            self._launch()
        n = len(self.buckets)
        for b, (work, since) in enumerate(self.works):
            with self.ctx.guard(
                f"gradient all_reduce (bucket {b + 1} of {n}, {self.flats[b].numel():,} elements)", since=since
            ):
                work.wait()
            flat = self.flats[b].div_(self.ctx.world_size)
            grads, present = flat[: self.offsets[b][-1]], flat[self.offsets[b][-1] :]
            for i, p in enumerate(self.buckets[b]):
                # A rank without this gradient asks whether any rank had one (a host read, only in that case).
                if p.grad is not None or bool(present[i] > 0):
                    p.grad = grads[self.offsets[b][i] : self.offsets[b][i + 1]].view_as(p)
