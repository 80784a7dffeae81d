"""CPU backend: plain MuJoCo, worlds stepped in parallel threads by `mujoco.batch`."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import torch
from mujoco import batch as mjbatch

from ufo_core.sim.backend import (
    RANDOMIZABLE_FIELDS,
    SNAPSHOT_FIELDS,
    SimState,
    SimulationFailed,
    body_velocities,
)
from ufo_core.sim.model_builder import CONTACT_SENSOR_SIGN, SimModel


class MujocoCpuBackend:
    def __init__(self, sim: SimModel, num_worlds: int, *, threads: int | None = None):
        self.sim = sim
        self.num_worlds = num_worlds
        self.device = torch.device("cpu")
        m = sim.model
        self._batch = mjbatch.Batch(m, nsim=num_worlds, nthread=threads or os.cpu_count() or 1, persistent=True)
        self._qpos, self._qvel, self._ctrl, self._warmstart = (self._batch.bind(f) for f in
                                                               ("qpos", "qvel", "ctrl", "qacc_warmstart"))
        self._sensor = sim.contact_sensor_adr[:, None] + np.arange(3)
        self._root_of = torch.as_tensor(m.body_rootid[1:], dtype=torch.long)
        self._expanded: dict[str, np.ndarray] = {}
        self._batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL.value)

    def set_state(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        idx = ids.cpu().numpy()
        self._qpos[idx] = qpos.cpu().double().numpy()
        self._qvel[idx] = qvel.cpu().double().numpy()
        self._warmstart[idx] = 0.0  # a fresh start: the solver must not warm-start from the world's past
        self._run(self._batch.forward, idx, stage=mujoco.mjtStage.mjSTAGE_VEL.value)

    def add_velocity(self, ids: torch.Tensor, delta: torch.Tensor) -> None:
        idx = ids.cpu().numpy()
        self._qvel[idx] += delta.cpu().double().numpy()
        self._run(self._batch.forward, idx, stage=mujoco.mjtStage.mjSTAGE_VEL.value)

    def step(self, ctrl: torch.Tensor, substeps: int) -> None:
        self._ctrl[:] = ctrl.cpu().double().numpy()
        self._run(self._batch.step, None, nstep=substeps, stage=mujoco.mjtStage.mjSTAGE_VEL.value)

    def _run(self, call, ids, **kwargs) -> None:
        try:
            call(ids, **kwargs)
        except mjbatch.SimulationError as exc:
            raise SimulationFailed(f"MuJoCo failed in worlds {list(exc.ids)[:8]}: {exc}") from None

    def state(self) -> SimState:
        b = self._batch

        def get(name: str) -> torch.Tensor:
            return torch.tensor(b.bind(name), dtype=torch.float32)

        body_pos, cvel, com = get("xpos")[:, 1:], get("cvel")[:, 1:], get("subtree_com")
        lin, ang = body_velocities(cvel, body_pos, com, self._root_of)
        sensors = CONTACT_SENSOR_SIGN * torch.tensor(b.bind("sensordata")[:, self._sensor], dtype=torch.float32)
        return SimState(qpos=get("qpos"), qvel=get("qvel"), body_pos=body_pos, body_quat=get("xquat")[:, 1:],
                        body_lin_vel=lin, body_ang_vel=ang, contact_force=sensors,
                        actuator_force=get("actuator_force"))

    def check(self) -> None:
        """Raise SimulationFailed if a world's state is not finite. (MuJoCo C sizes its buffers dynamically,
        so there is no contact overflow to report here; failures inside a step already raise.)"""
        bad = ~(np.isfinite(self._qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1))
        if bad.any():
            raise SimulationFailed(f"MuJoCo diverged (non-finite state) in worlds {np.flatnonzero(bad)[:8].tolist()}")

    def set_model_field(self, name: str, values: torch.Tensor) -> None:
        field = self._field(name)
        field[:] = values.cpu().double().numpy().reshape(field.shape)
        self._batch.set_const()

    def model_field(self, name: str) -> torch.Tensor:
        """float64, so that writing back values a randomisation left alone changes nothing."""
        return torch.from_numpy(np.array(self._field(name)))

    def snapshot(self) -> dict[str, torch.Tensor]:
        data = {f: torch.from_numpy(np.array(self._batch.bind(f))) for f in SNAPSHOT_FIELDS}
        return data | {f: self.model_field(f) for f in RANDOMIZABLE_FIELDS}

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        for f in RANDOMIZABLE_FIELDS:
            self.set_model_field(f, snapshot[f])
        for f in SNAPSHOT_FIELDS:
            self._batch.bind(f)[:] = snapshot[f].numpy()
        self._run(self._batch.forward, None, stage=mujoco.mjtStage.mjSTAGE_VEL.value)

    def _field(self, name: str) -> np.ndarray:
        if name not in RANDOMIZABLE_FIELDS:
            raise ValueError(f"'{name}' is not randomisable; choose from {RANDOMIZABLE_FIELDS}")
        if name not in self._expanded:
            self._expanded[name] = self._batch.expand(name)
        return self._expanded[name]
