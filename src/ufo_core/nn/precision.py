"""Mixed precision for the networks: their hidden layers may run their matmuls in bfloat16, while each
network's output layer, and everything outside the networks (losses, TD targets, F·B products, optimizer
state), stays in float32.

Why the split: the hidden layers carry almost all of the FLOPs, and bfloat16 doubles the tensor-core rate on
the cards we train on; but a TD residual or a successor-measure product formed from bfloat16 values (8
mantissa bits) would carry ~0.4 % noise on values of order 100, which TD learning compounds. So the
boundary is each network's last layer: it reads float32 (the residual stream stays float32 anyway) and
returns float32, and the losses never see a bfloat16 tensor.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor, nn


class MixedPrecisionNetwork(nn.Module):
    """A network whose hidden layers run under autocast to `compute_dtype` (None: float32 throughout)."""

    compute_dtype: torch.dtype | None = None

    @contextlib.contextmanager
    def hidden_precision(self, x: Tensor) -> Iterator[None]:
        if self.compute_dtype is None:
            yield
            return
        with torch.autocast(x.device.type, dtype=self.compute_dtype):
            yield

    @staticmethod
    @contextlib.contextmanager
    def output_precision(x: Tensor) -> Iterator[None]:
        """float32 inside, whatever autocast the caller runs under."""
        with torch.autocast(x.device.type, enabled=False):
            yield


def set_compute_dtype(module: nn.Module, dtype: torch.dtype | None) -> None:
    """Set the hidden-layer precision of every mixed-precision network inside `module` (None: float32)."""
    if dtype not in (None, torch.float32, torch.bfloat16):
        raise ValueError(f"compute dtype must be float32 or bfloat16, got {dtype}")
    for m in module.modules():
        if isinstance(m, MixedPrecisionNetwork):
            m.compute_dtype = None if dtype == torch.float32 else dtype


def widen(x: Tensor) -> Tensor:
    """A half-precision activation as float32; float32 and float64 pass through unchanged."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x
