"""How the networks execute: in which precision, and whether compiled.

Mixed precision: the hidden layers may run their matmuls in bfloat16, while each network's output layer, and
everything outside the networks (losses, TD targets, F·B products, optimizer state), stays in float32.

Why the split: the hidden layers carry almost all of the FLOPs, and bfloat16 doubles the tensor-core rate on
the cards we train on; but a TD residual or a successor-measure product formed from bfloat16 values (8
mantissa bits) would carry ~0.4 % noise on values of order 100, which TD learning compounds. So the
boundary is each network's last layer: it reads float32 (the residual stream stays float32 anyway) and
returns float32, and the losses never see a bfloat16 tensor.

Compilation (torch.compile): an eager residual block is a chain of memory-bound kernels (layer norm, cast,
Mish, residual add, and their backwards) around each matmul; on the paper's networks they take most of an
update's GPU time (docs/benchmarks.md). Compiled, each chain fuses into a few kernels. Only calls inside
`compiled_calls()` (an agent's learn step, whose shapes are fixed) use the compiled code; acting and evaluation,
whose batch sizes vary, stay eager rather than recompiling per size. A network whose loss differentiates through
its own input gradient (the discriminator's gradient penalty) is not compiled: compiled code has no double
backward.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor, nn

_compiled_calls = False


@contextlib.contextmanager
def compiled_calls() -> Iterator[None]:
    """Within this block, networks with a compiled twin (`compile_networks`) run it."""
    global _compiled_calls
    previous, _compiled_calls = _compiled_calls, True
    try:
        yield
    finally:
        _compiled_calls = previous


class MixedPrecisionNetwork(nn.Module):
    """A network whose hidden layers run under autocast to `compute_dtype` (None: float32 throughout) and that
    may have a compiled twin. Subclasses implement `compute` (what `forward` would be)."""

    compute_dtype: torch.dtype | None = None
    #: whether `compile_networks` may compile it (False: its loss needs a double backward)
    compilable: bool = True
    _compiled = None

    def forward(self, *inputs: Tensor) -> Tensor:
        if self._compiled is not None and _compiled_calls:
            return self._compiled(*inputs)
        return self.compute(*inputs)

    def compute(self, *inputs: Tensor) -> Tensor:
        raise NotImplementedError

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


def eager_float32(module: nn.Module) -> None:
    """Make every network inside `module` run eagerly in float32 (exported copies: ONNX traces `compute`)."""
    set_compute_dtype(module, None)
    for m in module.modules():
        if isinstance(m, MixedPrecisionNetwork):
            m._compiled = None


def compile_networks(module: nn.Module) -> None:
    """Give every compilable network inside `module` a compiled twin, used within `compiled_calls()`."""
    import torch._dynamo.config as dynamo_config

    networks = [m for m in module.modules() if isinstance(m, MixedPrecisionNetwork) and m.compilable]
    # one compiled graph per network shape and grad mode (online and target copies, F in the actor's loss...)
    dynamo_config.recompile_limit = max(dynamo_config.recompile_limit, 4 * len(networks))
    for m in networks:
        m._compiled = torch.compile(m.compute, dynamic=False)


def widen(x: Tensor) -> Tensor:
    """A half-precision activation as float32; float32 and float64 pass through unchanged."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x
