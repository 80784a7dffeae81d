"""Rank 0's window priorities for every rank's sampler: only rank 0 evaluates, every rank samples."""

from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist

from ufo_core.train.distributed.group import Distributed


def priorities_from_rank0(ctx: Distributed, priorities: np.ndarray) -> np.ndarray:
    """Rank 0's clip priorities (after its evaluation) for every rank's sampler."""
    if not ctx.group:
        return priorities
    t = torch.as_tensor(priorities, dtype=torch.float64, device=ctx.device)
    with ctx.guard("broadcast of rank 0's clip priorities"):
        dist.broadcast(t, src=0)
    return t.cpu().numpy()
