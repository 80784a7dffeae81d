"""The simulator backend contract: many worlds of one SimModel, stepped together, state as torch tensors.

The environment computes observations, rewards and resets on these tensors only, so it is the same code on
the CPU (MuJoCo, threads) and the GPU (MuJoCo-Warp, CUDA graphs). Quaternions are (w, x, y, z); bodies
exclude the world body, in model order; velocities are world-frame, at the body origins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from ufo_core.errors import UfoError
from ufo_core.sim.model_builder import SimModel

#: Model fields a backend can set per world (domain randomisation), with their per-world shapes.
RANDOMIZABLE_FIELDS = ("body_mass", "body_ipos", "geom_friction")
#: The data fields that, with the model fields above, make a world's next step exactly reproducible: the solver
#: warm start matters as much as positions and velocities.
SNAPSHOT_FIELDS = ("qpos", "qvel", "qacc_warmstart", "ctrl", "time")


class SimulationFailed(UfoError):
    """The simulator reported wrong physics: a diverged (non-finite) state or an overflowed buffer."""


@dataclass
class SimState:
    """A snapshot (or live views) of every world's state, float32 on the backend's device."""

    qpos: torch.Tensor  # (N, nq)
    qvel: torch.Tensor  # (N, nv)
    body_pos: torch.Tensor  # (N, B, 3)
    body_quat: torch.Tensor  # (N, B, 4)
    body_lin_vel: torch.Tensor  # (N, B, 3)
    body_ang_vel: torch.Tensor  # (N, B, 3)
    contact_force: torch.Tensor  # (N, S, 3): net contact force on each sensed body (SimModel.sensor_bodies), world
    # frame: + z for a foot standing on the floor
    actuator_force: torch.Tensor  # (N, nu): the PD torques after clamping


class SimBackend(Protocol):
    sim: SimModel
    num_worlds: int
    device: torch.device

    def set_state(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite the state of worlds `ids` and recompute their kinematics and velocities."""

    def add_velocity(self, ids: torch.Tensor, delta: torch.Tensor) -> None:
        """qvel[ids] += delta (k, nv), positions untouched, velocities recomputed: a push."""

    def step(self, ctrl: torch.Tensor, substeps: int) -> None:
        """Hold the PD targets `ctrl` (N, nu) for `substeps` physics steps in every world."""

    def state(self) -> SimState:
        """The current state of every world (positions and velocities at the same instant)."""

    def check(self) -> None:
        """Raise if any world's physics is wrong (buffer overflow, non-finite state). May wait for the device:
        the environment calls it every `EnvConfig.check_every` steps, not after each step."""

    def set_model_field(self, name: str, values: torch.Tensor) -> None:
        """Per-world values (N, ...) of a model field in RANDOMIZABLE_FIELDS."""

    def model_field(self, name: str) -> torch.Tensor:
        """Current per-world values (N, ...) of a model field in RANDOMIZABLE_FIELDS, at the backend's native
        precision (float64 on the CPU), so that unchanged entries survive a write-back exactly."""

    def snapshot(self) -> dict[str, torch.Tensor]:
        """Copies of SNAPSHOT_FIELDS and RANDOMIZABLE_FIELDS of every world at native precision (checkpoints)."""

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        """Put back a `snapshot()` of a backend with the same model and world count."""


def body_velocities(cvel: torch.Tensor, body_pos: torch.Tensor, subtree_com: torch.Tensor,
                    root_of: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame (linear velocity at the body origin, angular velocity) from MuJoCo's com-based `cvel`
    (N, B, 6: rotation, translation about the subtree centre of mass of each body's root)."""
    ang = cvel[..., :3]
    lin = cvel[..., 3:] + torch.cross(ang, body_pos - subtree_com[:, root_of], dim=-1)
    return lin, ang
