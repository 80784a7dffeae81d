"""Choose a simulator backend: `auto` takes MuJoCo-Warp when CUDA is available, MuJoCo on the CPU otherwise."""

from __future__ import annotations

from ufo_core.errors import ConfigError
from ufo_core.sim.model_builder import SimModel


def cuda_available() -> bool:
    try:
        import torch

        return torch.cuda.is_available()
    except ImportError:  # pragma: no cover - torch is a dependency
        return False


def make_backend(sim: SimModel, num_worlds: int, kind: str = "auto", *, threads: int | None = None):
    if kind == "auto":
        kind = "mujoco-warp" if cuda_available() else "mujoco"
    if kind == "mujoco":
        from ufo_core.sim.cpu import MujocoCpuBackend

        return MujocoCpuBackend(sim, num_worlds, threads=threads)
    if kind == "mujoco-warp":
        try:
            from ufo_core.sim.warp import MujocoWarpBackend
        except ImportError as exc:
            raise ConfigError(f"backend 'mujoco-warp' needs mujoco-warp and warp-lang ({exc}); install the "
                              "`ufo[warp]` extra", field="backend") from None
        return MujocoWarpBackend(sim, num_worlds)
    raise ConfigError(f"unknown backend '{kind}' (auto, mujoco, mujoco-warp)", field="backend")
