"""GPU backend: MuJoCo-Warp, every world in one batch on a CUDA device (or on warp's CPU device, for checks).

It mirrors `MujocoCpuBackend` on the same SimModel: `step` holds the PD targets for `substeps` physics steps
and then recomputes kinematics and velocities at the new state (C MuJoCo's mjSTAGE_VEL), so that `state()`
has positions and velocities at one instant, while actuator and contact forces describe the last substep
(the only one whose sensors are evaluated).

Speed comes from three things: the state stays on the device and `state()` hands out zero-copy torch views
of warp's arrays; on CUDA each call's kernels (all substeps and the velocity stage) are captured once in a
CUDA graph and replayed; and nothing in `step` or `set_state` waits for the device. The price is that
mjwarp's fixed-size contact and constraint buffers can overflow, which drops contacts or constraints and
makes the physics silently wrong. mjwarp flags that per world; `overflowed()` and `check()` read the flags,
and they synchronise with the device, so the environment calls `check()` every few steps, not every step.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable, Iterator

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from ufo_core.sim.backend import (
    RANDOMIZABLE_FIELDS,
    SNAPSHOT_FIELDS,
    SimState,
    SimulationFailed,
    body_velocities,
)
from ufo_core.sim.model_builder import CONTACT_SENSOR_SIGN, SimModel

# warp 1.19 has no `config.quiet`; its banner is logged at INFO level when warp initialises (lazily).
wp.config.log_level = wp.LOG_WARNING

#: Model fields that mj_setConst derives from body_mass and body_ipos. They get a world dimension too, so
#: that each world's constraint weights and subtree masses follow its own randomised masses.
_DERIVED_FIELDS = ("body_subtreemass", "body_invweight0", "dof_invweight0", "tendon_invweight0", "actuator_acc0")
#: Randomisable fields that mj_setConst reads (friction only enters at contact time).
_SETCONST_INPUTS = ("body_mass", "body_ipos")

#: Overflows after which mjwarp dropped contacts or constraints: the state is wrong. The two solver iteration
#: flags only say that a solve stopped at its iteration limit, which C MuJoCo accepts silently as well.
FATAL_OVERFLOW = mjw.OverflowType.ALL & ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)


@functools.cache
def _init_warp() -> None:
    """Initialise warp once. On a machine without a CUDA driver its native library prints a warning to the
    process's stderr; that is the expected case there (this backend then runs on warp's CPU device), so the
    line is kept out of the output."""
    stderr = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(stderr, 2)
        os.close(stderr)


def cuda_available() -> bool:
    """Whether warp can run on a CUDA device (what `--backend auto` asks before choosing this backend)."""
    _init_warp()
    return wp.is_cuda_available()


class MujocoWarpBackend:
    """`num_worlds` worlds of `sim` in MuJoCo-Warp on warp `device` (default: cuda:0 if there is one, else
    cpu). `nconmax` (contacts) and `njmax` (constraint rows) are per world: contacts share one pool of
    num_worlds·nconmax, constraint rows are capped per world. 64/300 hold for the G1; if they are exceeded,
    `check()` raises. `graph=False` runs the kernels directly on CUDA too (for debugging)."""

    def __init__(self, sim: SimModel, num_worlds: int, *, device: str | None = None, nconmax: int = 64,
                 njmax: int = 300, graph: bool = True):
        _init_warp()
        self.sim = sim
        self.num_worlds = num_worlds
        self.nconmax, self.njmax = nconmax, njmax
        self._wp_device = wp.get_device(device)
        self.device = torch.device(wp.device_to_torch(self._wp_device))
        cuda = self._wp_device.is_cuda
        self._graphs: dict[str, wp.Graph] | None = {} if cuda and graph else None
        # All device work runs on one private stream, ordered after the caller's current stream on entry and
        # before it on exit (events, not host waits), so callers need not know about it.
        self._stream = torch.cuda.Stream(self.device) if cuda else None
        self._wp_stream = wp.stream_from_torch(self._stream) if cuda else None

        mjm = sim.model
        batched = [f for f in (*RANDOMIZABLE_FIELDS, *_DERIVED_FIELDS) if getattr(mjm, f).size > 0]
        with wp.ScopedDevice(self._wp_device):
            self._m = mjw.put_model(mjm, batch_sizes=dict.fromkeys(batched, num_worlds))
            # A fresh MjData (qpos0, no contacts yet) as the initial state, like the CPU backend's.
            self._d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=num_worlds, nconmax=nconmax, njmax=njmax)
        self._m.opt.warn_overflow = 0  # no per-step prints: overflows are reported by check()
        wp.synchronize_device(self._wp_device)

        d = self._d
        self._qpos, self._qvel, self._ctrl = wp.to_torch(d.qpos), wp.to_torch(d.qvel), wp.to_torch(d.ctrl)
        self._xpos, self._xquat = wp.to_torch(d.xpos)[:, 1:], wp.to_torch(d.xquat)[:, 1:]
        self._cvel, self._subtree_com = wp.to_torch(d.cvel)[:, 1:], wp.to_torch(d.subtree_com)
        self._actuator_force, self._overflow = wp.to_torch(d.actuator_force), wp.to_torch(d.overflow)
        self._sensordata, self._warmstart = wp.to_torch(d.sensordata), wp.to_torch(d.qacc_warmstart)
        adr, count = sim.contact_sensor_adr, len(sim.contact_sensor_adr)
        # The sensors are usually adjacent, which makes their forces a plain view; otherwise state() gathers.
        adjacent = count > 0 and np.array_equal(adr, adr[0] + 3 * np.arange(count))
        self._contact_view = (self._sensordata[:, adr[0]:adr[0] + 3 * count].unflatten(1, (count, 3))
                              if adjacent else None)
        self._contact_index = torch.as_tensor(adr[:, None] + np.arange(3), device=self.device)
        self._root_of = torch.as_tensor(mjm.body_rootid[1:], dtype=torch.long, device=self.device)
        self._fields = {name: wp.to_torch(getattr(self._m, name)) for name in RANDOMIZABLE_FIELDS}
        with self._on_stream():
            self._run("velocity", self._velocity_stage)

    # ------------------------------------------------------------------ SimBackend
    def set_state(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        with self._on_stream():
            ids = ids.to(self.device, torch.long)
            self._qpos[ids] = qpos.to(self.device, torch.float32)
            self._qvel[ids] = qvel.to(self.device, torch.float32)
            self._warmstart[ids] = 0.0  # a fresh start: the solver must not warm-start from the world's past
            # All worlds are recomputed; for the others this reproduces what they already hold.
            self._run("velocity", self._velocity_stage)

    def add_velocity(self, ids: torch.Tensor, delta: torch.Tensor) -> None:
        with self._on_stream():
            ids = ids.to(self.device, torch.long)
            self._qvel[ids] += delta.to(self.device, torch.float32)
            self._run("velocity", self._velocity_stage)

    def step(self, ctrl: torch.Tensor, substeps: int) -> None:
        with self._on_stream():
            self._ctrl.copy_(ctrl)
            self._run(f"step{substeps}", functools.partial(self._substeps, substeps))

    def state(self) -> SimState:
        """Live views of warp's arrays (they change with the next call), except the body velocities, which
        are computed from them."""
        lin, ang = body_velocities(self._cvel, self._xpos, self._subtree_com, self._root_of)
        return SimState(qpos=self._qpos, qvel=self._qvel, body_pos=self._xpos, body_quat=self._xquat,
                        body_lin_vel=lin, body_ang_vel=ang, contact_force=self._contact_forces(),
                        actuator_force=self._actuator_force)

    def set_model_field(self, name: str, values: torch.Tensor) -> None:
        field = self._field(name)
        with self._on_stream():
            field.copy_(values.to(self.device, torch.float32).reshape(field.shape))
            if name in _SETCONST_INPUTS:
                mjw.set_const(self._m, self._d)
                # set_const leaves subtree_com at the new masses but cvel about the old ones.
                self._velocity_stage()
                if self._stream is not None:
                    self._stream.synchronize()  # set_const's scratch arrays must be done with before they go

    def model_field(self, name: str) -> torch.Tensor:
        with self._on_stream():
            return self._field(name).clone()

    def snapshot(self) -> dict[str, torch.Tensor]:
        with self._on_stream():
            data = {f: wp.to_torch(getattr(self._d, f)).clone() for f in SNAPSHOT_FIELDS}
            return data | {f: self._field(f).clone() for f in RANDOMIZABLE_FIELDS}

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        for f in RANDOMIZABLE_FIELDS:
            self.set_model_field(f, snapshot[f])
        with self._on_stream():
            for f in SNAPSHOT_FIELDS:
                wp.to_torch(getattr(self._d, f)).copy_(snapshot[f].to(self.device))
            self._run("velocity", self._velocity_stage)

    # ------------------------------------------------------------------ overflow
    def overflow_flags(self) -> torch.Tensor:
        """(N,) int32 OverflowType bits of each world since it was created (they never clear). Host sync."""
        with self._on_stream():
            return self._overflow.clone()

    def overflowed(self) -> bool:
        """Whether any world lost contacts or constraints to a full buffer, i.e. its physics is wrong."""
        return bool((self.overflow_flags() & int(FATAL_OVERFLOW)).any())

    def check(self) -> None:
        """Raise SimulationFailed if a buffer overflowed or a world diverged (non-finite state). This waits for
        the device, so call it every N steps rather than after every step."""
        flags = self.overflow_flags().cpu().numpy() & int(FATAL_OVERFLOW)
        if flags.any():
            worlds = np.flatnonzero(flags)
            kinds = list(mjw.OverflowType(int(np.bitwise_or.reduce(flags))))  # the single flags that are set
            advice = dict.fromkeys(self._remedy(f) for f in kinds)
            raise SimulationFailed(
                f"MuJoCo-Warp overflowed ({', '.join(f.name for f in kinds)}) in {worlds.size} of {self.num_worlds} "
                f"worlds (first: {worlds[:8].tolist()}): contacts or constraints were dropped, so the physics is "
                f"wrong. Raise {' and '.join(advice)}.")
        with self._on_stream():
            bad = ~(torch.isfinite(self._qpos).all(1) & torch.isfinite(self._qvel).all(1))
        if bad.any():
            worlds = torch.nonzero(bad).flatten().cpu()
            raise SimulationFailed(f"MuJoCo-Warp diverged (non-finite state) in {worlds.numel()} worlds "
                                   f"(first: {worlds[:8].tolist()})")

    def _remedy(self, flag: mjw.OverflowType) -> str:
        if flag in (mjw.OverflowType.NEFC, mjw.OverflowType.NJMAX_NNZ):
            return f"njmax (constraint rows per world, now {self.njmax})"
        if flag in (mjw.OverflowType.BROADPHASE, mjw.OverflowType.NARROWPHASE, mjw.OverflowType.CCD):
            return f"nconmax (contacts per world, now {self.nconmax})"
        if flag == mjw.OverflowType.CONTACT_MATCH:
            return f"the model numeric 'contact_sensor_maxmatch' (now {self._m.opt.contact_sensor_maxmatch})"
        return f"the mjwarp limit behind {flag.name}"

    # ------------------------------------------------------------------ internals
    def _velocity_stage(self) -> None:
        """Kinematics, centre-of-mass quantities and velocities at the current qpos/qvel (mjSTAGE_VEL's part
        that SimState reads: xpos, xquat, subtree_com, cvel)."""
        mjw.kinematics(self._m, self._d)
        mjw.com_pos(self._m, self._d)
        mjw.com_vel(self._m, self._d)

    def _substeps(self, n: int) -> None:
        """n physics steps, with the sensors evaluated in the last one only: nothing reads them in between,
        and mjwarp's contact sensors match every sensor against the whole contact pool of all worlds, which
        is real work at thousands of worlds. The flag is read when kernels are launched (and captured)."""
        flags = self._m.opt.disableflags
        self._m.opt.disableflags = flags | int(mjw.DisableBit.SENSOR)
        try:
            for _ in range(n - 1):
                mjw.step(self._m, self._d)
        finally:
            self._m.opt.disableflags = flags
        mjw.step(self._m, self._d)
        self._velocity_stage()

    def _run(self, key: str, stage: Callable[[], None]) -> None:
        """Run `stage`; on CUDA with graphs, replay the graph captured for `key`. The first call runs the
        kernels directly, since that compiles and loads them (capture cannot), then records the graph
        without running it again."""
        if self._graphs is None:
            stage()
            return
        graph = self._graphs.get(key)
        if graph is not None:
            wp.capture_launch(graph, stream=self._wp_stream)
            return
        stage()
        self._stream.synchronize()  # the direct run's scratch arrays must be done with before they go
        with wp.ScopedCapture(device=self._wp_device, stream=self._wp_stream, force_module_load=False) as capture:
            stage()
        self._graphs[key] = capture.graph

    @contextlib.contextmanager
    def _on_stream(self) -> Iterator[None]:
        if self._stream is None:
            yield
            return
        caller = torch.cuda.current_stream(self.device)
        self._stream.wait_stream(caller)
        with torch.cuda.stream(self._stream), wp.ScopedStream(self._wp_stream, sync_enter=False):
            yield
        caller.wait_stream(self._stream)

    def _field(self, name: str) -> torch.Tensor:
        if name not in RANDOMIZABLE_FIELDS:
            raise ValueError(f"'{name}' is not randomisable; choose from {RANDOMIZABLE_FIELDS}")
        return self._fields[name]

    def _contact_forces(self) -> torch.Tensor:
        """(N, S, 3) net contact forces on the sensed bodies, from sensordata (which holds minus that)."""
        raw = self._contact_view if self._contact_view is not None else self._sensordata[:, self._contact_index]
        return CONTACT_SENSOR_SIGN * raw

