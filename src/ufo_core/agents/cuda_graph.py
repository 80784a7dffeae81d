"""A learner step recorded once as a CUDA graph and replayed, so that an update costs one launch instead of
thousands.

Why: an eager update of the paper-size networks issues a few thousand small kernels from Python; at batch 1024
the GPU finishes each faster than Python launches the next, so the update is bound by the host (see
docs/benchmarks.md). A graph replays the same kernels with no Python in between.

What the step may do: read its input tensors, read and update module state in place (parameters, optimizer
state, normalizer statistics, random generators registered here), and return a dict of tensors. What it may
not do: synchronise with the host (`.item()`, a Python `if` on a tensor), change shapes, or depend on Python
state that changes between calls. A step that branches on Python state gets one graph per branch (`key`).

The outputs, and any tensor the step stores on an object, are static: each replay overwrites them in place,
so a caller that keeps a value past the next step must copy it (the trainer's metric sums do).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

Step = Callable[[dict[str, Tensor]], dict[str, Tensor]]


@dataclass
class _Recorded:
    graph: torch.cuda.CUDAGraph
    inputs: dict[str, Tensor]
    outputs: dict[str, Tensor]


class GraphedStep:
    def __init__(self, step: Step, *, enabled: bool, generators: Sequence[torch.Generator] = (),
                 warmup: int = 3):
        """`enabled` False runs `step` eagerly on every call (CPUs, or a user who wants eager). `generators`:
        the non-default CUDA generators the step draws from (each replay advances them as eager calls would).
        `warmup` eager calls per key come first: they initialise optimizer state and library workspaces,
        which a capture must find already allocated."""
        if enabled and not torch.cuda.is_available():
            raise ValueError("CUDA graphs need a CUDA device; set train.cuda_graphs=false on this machine")
        self.step, self.enabled, self.generators, self.warmup = step, enabled, list(generators), warmup
        self._recorded: dict[Hashable, _Recorded] = {}
        self._calls: dict[Hashable, int] = {}

    def reset(self) -> None:
        """Forget the recorded graphs (they point at tensors a state load may have replaced, e.g. optimizer
        moments); the next calls warm up and record again."""
        self._recorded.clear()
        self._calls.clear()

    def __call__(self, inputs: dict[str, Tensor], key: Hashable = None) -> dict[str, Tensor]:
        if not self.enabled:
            return self.step(inputs)
        recorded = self._recorded.get(key)
        if recorded is not None:
            _check_like(recorded.inputs, inputs)
            for name, value in inputs.items():
                recorded.inputs[name].copy_(value)
            recorded.graph.replay()
            return recorded.outputs
        calls = self._calls.get(key, 0)
        self._calls[key] = calls + 1
        if calls < self.warmup:
            return self._on_side_stream(inputs)
        return self._record(inputs, key)

    def _on_side_stream(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        """An eager call on a side stream, as PyTorch's capture recipe asks for warm-up iterations."""
        side, current = torch.cuda.Stream(), torch.cuda.current_stream()
        side.wait_stream(current)
        with torch.cuda.stream(side):
            out = self.step(inputs)
        current.wait_stream(side)
        return out

    def _record(self, inputs: dict[str, Tensor], key: Hashable) -> dict[str, Tensor]:
        static = {name: value.clone() for name, value in inputs.items()}
        torch.cuda.synchronize()
        torch.cuda.empty_cache()  # the warm-up's activations go back before the graph takes its own pool
        graph = torch.cuda.CUDAGraph()
        for generator in self.generators:
            graph.register_generator_state(generator)
        with torch.cuda.graph(graph):
            outputs = self.step(static)
        self._recorded[key] = _Recorded(graph, static, outputs)
        graph.replay()  # capture records without running: this call's step happens now
        return outputs


def _check_like(static: dict[str, Tensor], inputs: dict[str, Tensor]) -> None:
    if static.keys() != inputs.keys():
        raise ValueError(f"a recorded step got inputs {sorted(inputs)}, recorded with {sorted(static)}")
    for name, value in inputs.items():
        if value.shape != static[name].shape or value.dtype != static[name].dtype:
            raise ValueError(f"a recorded step's input '{name}' changed from {tuple(static[name].shape)} "
                             f"{static[name].dtype} to {tuple(value.shape)} {value.dtype}: a CUDA graph replays fixed "
                             "shapes (set train.cuda_graphs=false for a run whose batch changes)")
