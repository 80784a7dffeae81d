"""The simulated robot backend: MuJoCo stepping the deploy model at the contract's physics rate with the
training PD (Kp, Kd and effort limits of the contract, in the model's actuators) and the training colliders
(the contract's `control.colliders`, checked when the bundle is loaded), pushes injectable.

It is the `Backend` the robot node drives; a hardware backend (`ufo_core.deploy.unitree`) offers the same
methods. The DDS-speaking sim robot (`ufo_core.deploy.dds_sim`) drives it with a low-level command's own PD
(`apply_pd`) instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np

from ufo_core.deploy.contract import Contract
from ufo_core.deploy.robot_model import DeployModel


class Backend(Protocol):
    """What the robot node drives: the sim robot here, or a hardware backend (`ufo_core.deploy.unitree`)."""

    decimation: int  # physics (or low-level) ticks per control step
    tick_s: float
    default_pos: np.ndarray  # the contract's default joint pose, where HOLD ramps to

    def state(self) -> dict[str, np.ndarray]:
        """The newest joint and IMU state (contract order)."""
        ...

    def state_age_s(self) -> float:
        """How old that state is: a robot whose state stops coming is lost, and must not be driven on it."""
        ...

    def command(self, targets: np.ndarray) -> None:
        """PD to these joint targets (already checked by the safety filter)."""
        ...

    def self_damped(self) -> bool:
        """Whether the backend damps by its own watchdog and ignores targets until `damp` is called."""
        ...

    def damp(self) -> None:
        """Kp 0, the contract's Kd, target velocity 0, until the next command."""
        ...

    def advance(self) -> None:
        """One tick of the robot node's loop (the sim steps its physics; hardware checks its writer)."""
        ...

    def push(self, lin_vel: np.ndarray, ang_vel: np.ndarray) -> None:
        """A velocity change of the root (tests); ValueError where that is not possible."""
        ...

    def status(self) -> dict[str, Any]:
        """The backend's part of the robot node's status message."""
        ...

    def close(self) -> None:
        """Release the robot (damping first, where the robot keeps its last command)."""
        ...


@dataclass
class SimRobot:
    """MuJoCo at `physics_hz` from the default standing pose (or `qpos`/`qvel`). With `record`, every target
    it receives and every control step's qpos are kept (tests)."""

    model: DeployModel
    record: bool = False
    qpos: np.ndarray | None = None
    qvel: np.ndarray | None = None
    received: list[tuple[float, np.ndarray | None]] = field(default_factory=list)  # (sim time, targets | None=damp)
    trajectory: list[np.ndarray] = field(default_factory=list)  # qpos when each command arrived

    def __post_init__(self) -> None:
        c, m = self.model.contract, self.model.model
        self.data = mujoco.MjData(m)
        self.data.qpos[:] = self.model.default_qpos if self.qpos is None else self.qpos
        if self.qvel is not None:
            self.data.qvel[:] = self.qvel
        self.kp, self.kd = np.asarray(c.robot.kp), np.asarray(c.robot.kd)
        self.decimation = round(c.control.physics_hz / c.control.control_hz)
        self.tick_s = 1.0 / c.control.physics_hz
        self.default_pos = np.asarray(c.robot.default_pos, dtype=np.float64)
        self._gain = m.actuator_gainprm[self.model.actuators, 0].copy()
        self._bias = m.actuator_biasprm[self.model.actuators, :3].copy()
        self.data.ctrl[self.model.actuators] = np.asarray(c.robot.default_pos)  # hold the default pose
        mujoco.mj_forward(m, self.data)

    @classmethod
    def open(cls, model_path: str | Path, contract_path: str | Path, record: bool = False) -> SimRobot:
        """From files (picklable arguments, for a node process)."""
        return cls(DeployModel(model_path, Contract.read(contract_path)), record=record)

    def state(self) -> dict[str, np.ndarray]:
        d, mdl = self.data, self.model
        return {"joint_pos": d.qpos[mdl.qpos_addr].copy(), "joint_vel": d.qvel[mdl.dof_addr].copy(),
                "root_quat": d.qpos[3:7].copy(), "base_ang_vel": d.qvel[3:6].copy(),  # free joint: local frame
                "root_pos": d.qpos[:3].copy()}

    def state_age_s(self) -> float:
        """Zero: the simulation lives in this process, its state is always the current one."""
        return 0.0

    def self_damped(self) -> bool:
        """Never: the sim has no watchdog of its own (the robot node's is the one)."""
        return False

    def command(self, targets: np.ndarray) -> None:
        self._set_pd(self._gain, self._bias)
        self.data.ctrl[self.model.actuators] = targets
        if self.record:
            self.received.append((self.data.time, np.array(targets)))
            self.trajectory.append(self.data.qpos.copy())

    def damp(self) -> None:
        """Kp = 0, Kd as trained, target velocity 0: τ = −Kd·q̇."""
        self._set_pd(np.zeros_like(self._gain), np.stack([0 * self.kd, 0 * self.kd, -self.kd], axis=-1))
        if self.record:
            self.received.append((self.data.time, None))

    def apply_pd(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray, tau: np.ndarray) -> None:
        """A motor driver's PD, per joint (contract order): τ = kp (q* − q) + kd (q̇* − q̇) + τ_ff, clamped at the
        effort limit by the actuators; the affine actuator takes it exactly (bias kd·q̇* + τ_ff, −kp, −kd)."""
        self._set_pd(np.asarray(kp, dtype=np.float64),
                     np.stack([np.asarray(kd) * dq + tau, -np.asarray(kp), -np.asarray(kd)], axis=-1))
        self.data.ctrl[self.model.actuators] = q

    def _set_pd(self, gain: np.ndarray, bias: np.ndarray) -> None:
        m = self.model.model
        m.actuator_gainprm[self.model.actuators, 0] = gain
        m.actuator_biasprm[self.model.actuators, :3] = bias

    def advance(self) -> None:
        mujoco.mj_step(self.model.model, self.data)

    def push(self, lin_vel: np.ndarray, ang_vel: np.ndarray) -> None:
        """A push as in training: a velocity change of the root, linear (world frame, x and y) and angular
        (root frame)."""
        if lin_vel.shape != (3,) or ang_vel.shape != (3,) or not np.isfinite([*lin_vel, *ang_vel]).all():
            raise ValueError(f"push of {lin_vel.tolist()}, {ang_vel.tolist()}: three finite numbers each")
        self.data.qvel[:2] += np.asarray(lin_vel, dtype=np.float64)[:2]
        self.data.qvel[3:6] += np.asarray(ang_vel, dtype=np.float64)
        mujoco.mj_forward(self.model.model, self.data)

    def status(self) -> dict[str, Any]:
        return {"sim_time": float(self.data.time)}

    def close(self) -> None:
        """Nothing to release: the simulation lives in this process's memory."""
