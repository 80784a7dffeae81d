"""Tensors packed into flat buffers by dtype, so that many tensors cross ranks in a few collectives, in the same
order on every rank."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor

#: elements per collective: large enough that a paper-size update is a handful of all-reduces, small enough
#: that the flattened copy stays a fraction of the gradients' memory
BUCKET_ELEMENTS = 2**26


def buckets(tensors: Iterable[Tensor], limit: int = BUCKET_ELEMENTS) -> list[list[Tensor]]:
    """`tensors` in their order, split by dtype into buckets of at most `limit` elements (a larger tensor
    gets a bucket of its own): the same on every rank for the same tensor shapes."""
    by_dtype: dict[torch.dtype, list[list[Tensor]]] = {}
    filled: dict[torch.dtype, int] = {}
    for t in tensors:
        groups = by_dtype.setdefault(t.dtype, [[]])
        if groups[-1] and filled[t.dtype] + t.numel() > limit:
            groups.append([])
            filled[t.dtype] = 0
        groups[-1].append(t)
        filled[t.dtype] = filled.get(t.dtype, 0) + t.numel()
    return [b for groups in by_dtype.values() for b in groups if b]


def flatten(bucket: list[Tensor], device: torch.device) -> Tensor:
    return torch.cat([t.detach().reshape(-1).to(device) for t in bucket])


def unflatten(flat: Tensor, bucket: list[Tensor]) -> None:
    offset = 0
    for t in bucket:
        n = t.numel()
        t.detach().copy_(flat[offset : offset + n].view_as(t))
        offset += n


def unique(items: Iterable[Any]) -> list[Any]:
    seen: set[int] = set()
    out = []
    for x in items:
        if id(x) not in seen:
            seen.add(id(x))
            out.append(x)
    return out
