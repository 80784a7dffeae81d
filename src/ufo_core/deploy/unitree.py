"""The `unitree` robot backend: Unitree's low-level DDS interface (G1; the "hg" messages of `unitree_hg`).

The robot node drives it like the sim robot (`Backend`): `command` hands it a validated joint target at the
policy's rate, `damp` switches to damping. A writer thread publishes `LowCmd_` on `rt/lowcmd` at 500 Hz,
Unitree's low-level rate, repeating the latest target between policy steps, each command carrying the
`mode_machine` of the latest `LowState_` and its CRC. Nothing is sent before a `LowState_` has told the
machine mode (the robot ignores commands with another one).

The writer keeps its own watchdog, the safety layer's rule (docs/deploy.md, "Faults"): a running target not
renewed within the timeout becomes damping (Kp 0, the contract's Kd, target velocity and torque 0), so the robot
damps even if the robot node's loop itself stalls; damping also follows when `rt/lowstate` falls silent. Damping
the writer chose itself is latched: targets are ignored until the robot node has damped too (`damp`), so that
PD never resumes at a target older than the outage; the robot node then ramps from the measured pose
(`ufo_core.deploy.robot_node`). Before the robot node's first target (start-up) the writer ramps the PD target
from the measured pose to the default pose over `ramp_s`, as Unitree's examples do, rather than jumping there.

Rates are counted, not inferred: `lowcmd_hz` is the number of commands written in the last second, beside the
p99 and largest gap between them and the share of damping commands (a tick the writer missed lowers the rate,
where 1/median(gap) would hide it).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from ufo_core.deploy.contract import Contract, ContractError
from ufo_core.deploy.dds import COMMAND_WRITER_QOS, DEFAULT_DOMAIN, STATE_READER_QOS, close, participant
from ufo_core.deploy.unitree_hg import LOWCMD_TOPIC, LOWSTATE_TOPIC, LowCmd_, LowState_, signed
from ufo_core.errors import UfoError

COMMAND_HZ = 500.0
CLOSE_DAMP_S = 0.1
MODE_PR = 0  # ankles commanded as pitch/roll joints (1 would be the A/B motor pair), the joints policies use
MOTOR_ON = 1


class UnitreeError(UfoError):
    """The Unitree backend cannot drive the robot as asked (no state from the robot, an unmapped joint)."""


def motor_indices(contract: Contract, motor_order: tuple[str, ...]) -> np.ndarray:
    """The robot's motor index of each contract joint, in the contract's order, from the robot spec's
    `dds_motor_order` (carried by the deploy model bundle). Every motor must be driven: a motor nobody commands
    would be sent mode 0 (off) and hang limp."""
    name = contract.robot.name
    if not motor_order:
        raise ContractError(f"robot '{name}' has no low-level motor order (its robot spec's dds_motor_order is "
                            "empty), so the unitree backend cannot drive it: add it to the robot plugin's spec and "
                            "write the deploy model again (`ufo deploy --write-model`)")
    table = {joint: i for i, joint in enumerate(motor_order)}
    joints = list(contract.robot.joint_names)
    unknown = [j for j in joints if j not in table]
    if unknown:
        raise ContractError(f"robot.joint_names: {unknown} are not motors of Unitree's {name} (its joints: "
                            f"{list(table)}); the export's robot spec must use Unitree's joint names")
    undriven = [j for j in table if j not in joints]
    if undriven:
        raise ContractError(f"robot.joint_names: the policy does not drive {undriven} of the {name}; export a "
                            f"policy for every motor of the robot")
    return np.array([table[j] for j in joints], dtype=np.int64)


@dataclass(frozen=True)
class UnitreeSettings:
    """How the backend joins the robot's DDS domain and paces its commands (picklable, for a node process)."""

    domain_id: int = DEFAULT_DOMAIN
    interface: str | None = None  # the NIC on the robot's network; "loopback" for the DDS sim robot
    timeout_s: float = 0.1  # a running target not renewed for this long becomes damping
    state_timeout_s: float = 5.0  # how long to wait for the robot's first LowState
    ramp_s: float = 2.0  # HOLD: time to move the target from the measured pose to the default pose
    command_hz: float = COMMAND_HZ
    motor_order: tuple[str, ...] = ()  # joint names by motor index: the deploy model's `motor_order`


class UnitreeBackend:
    """The robot node's `Backend` for a Unitree robot over DDS (see the module docstring)."""

    def __init__(self, contract: Contract, settings: UnitreeSettings):
        c = contract
        self.settings, self.motors = settings, motor_indices(c, settings.motor_order)
        self.kp, self.kd = np.asarray(c.robot.kp, dtype=np.float64), np.asarray(c.robot.kd, dtype=np.float64)
        self.default = self.default_pos = np.asarray(c.robot.default_pos, dtype=np.float64)
        # the robot node ticks at the physics rate to poll its command link; the robot's own clock is its own
        self.decimation = round(c.control.physics_hz / c.control.control_hz)
        self.tick_s = 1.0 / c.control.physics_hz
        self._lock = threading.Lock()
        self._kind = "hold"  # hold (ramp to the default pose) | run (the policy's target) | damp
        self._target = self.default.copy()
        self._last_command = 0.0
        self._hold: tuple[float, np.ndarray] | None = None  # (start, measured pose) of the HOLD ramp
        self._state: LowState_ | None = None
        self._state_time = 0.0
        self.sent = 0
        self.watchdog_damps = 0
        self._latched = False  # the writer damped by itself: targets are ignored until `damp`
        self._send_times: deque[tuple[float, bool]] = deque(maxlen=2 * int(settings.command_hz))  # (time, damping)
        self._error: BaseException | None = None
        self._msg = LowCmd_(mode_pr=MODE_PR)
        self._driven = [self._msg.motor_cmd[i] for i in self.motors.tolist()]
        for cmd, kd in zip(self._driven, self.kd.tolist(), strict=True):
            cmd.mode, cmd.kd = MOTOR_ON, kd
        self._kp_list, self._zero_kp = self.kp.tolist(), [0.0] * len(self.motors)
        self._dp = participant(settings.domain_id, settings.interface)
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self._cmd_topic = Topic(self._dp, LOWCMD_TOPIC, LowCmd_)
        self._state_topic = Topic(self._dp, LOWSTATE_TOPIC, LowState_)
        self._writer = DataWriter(self._dp, self._cmd_topic, COMMAND_WRITER_QOS)
        self._reader = DataReader(self._dp, self._state_topic, STATE_READER_QOS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="unitree-lowcmd", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + settings.state_timeout_s
        while self._state is None and time.monotonic() < deadline and self._thread.is_alive():
            time.sleep(0.01)
        if self._state is None:
            self.close()
            where = f"DDS domain {settings.domain_id}, interface {settings.interface or 'Cyclone default'}"
            raise UnitreeError(f"no {LOWSTATE_TOPIC} message ({where}) within {settings.state_timeout_s:g} s, so "
                               "mode_machine is unknown and no command is sent: is the robot on, is --interface the "
                               "NIC on the robot's network (192.168.123.x on a G1), is --dds-domain right?"
                               + (f" (the writer failed: {self._error!r})" if self._error else ""))

    @classmethod
    def open(cls, contract_path: str, settings: UnitreeSettings) -> UnitreeBackend:
        """From files (picklable arguments, for a node process)."""
        return cls(Contract.read(contract_path), settings)

    # ------------------------------------------------------------------ the Backend interface
    def state(self) -> dict[str, np.ndarray]:
        """The robot's joints (contract order) and its IMU (pelvis) from the latest LowState. The root position
        is not measured on the robot (zeros: no observation of the policy reads it)."""
        with self._lock:
            s = self._state
        motors = [s.motor_state[i] for i in self.motors]
        imu = s.imu_state
        return {"joint_pos": np.array([m.q for m in motors]), "joint_vel": np.array([m.dq for m in motors]),
                "root_quat": np.array(imu.quaternion, dtype=np.float64),
                "base_ang_vel": np.array(imu.gyroscope, dtype=np.float64), "root_pos": np.zeros(3)}

    def state_age_s(self) -> float:
        with self._lock:
            return time.monotonic() - self._state_time

    def self_damped(self) -> bool:
        with self._lock:
            return self._latched

    def command(self, targets: np.ndarray) -> None:
        with self._lock:
            if self._latched:
                return
            self._target = np.array(targets, dtype=np.float64)
            self._kind = "run"
            self._last_command = time.monotonic()

    def damp(self) -> None:
        with self._lock:
            self._kind = "damp"
            self._latched = False

    def advance(self) -> None:
        """One tick of the robot node: the robot runs on its own clock, so only check that the writer runs."""
        if not self._thread.is_alive():
            raise UnitreeError(f"the {LOWCMD_TOPIC} writer stopped: {self._error!r}")

    def push(self, lin_vel: np.ndarray, ang_vel: np.ndarray) -> None:
        raise ValueError("a real robot cannot be pushed by a message (push it by hand, in the harness)")

    def status(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            window = [(t, d) for t, d in self._send_times if now - t <= 1.0]
            state_age = now - self._state_time
            machine = self._state.mode_machine if self._state is not None else None
            kind, sent, damps = self._kind, self.sent, self.watchdog_damps
        times = np.asarray([t for t, _ in window] + [now])
        gaps = 1000.0 * np.diff(times) if len(window) else np.array([1000.0])
        return {"lowcmd_hz": float(len(window)), "lowcmd_gap_ms": {"p99": float(np.percentile(gaps, 99)),
                                                                   "max": float(gaps.max())},
                "lowcmd_damping": sum(d for _, d in window) / len(window) if window else 0.0, "lowcmd_sent": sent,
                "mode_machine": machine, "lowstate_age_ms": 1000.0 * state_age, "writer": kind,
                "writer_damps": damps}

    def close(self) -> None:
        """Damp, let damping commands go out for `CLOSE_DAMP_S` (the robot keeps the last one it got, and
        DDS delivers asynchronously: a writer deleted at once may take its last samples with it), then stop."""
        if self._thread.is_alive() and self._state is not None:
            self.damp()
            time.sleep(CLOSE_DAMP_S)
        self._stop.set()
        self._thread.join(1.0)
        close(self._reader, self._writer, self._state_topic, self._cmd_topic, self._dp)

    # ------------------------------------------------------------------ the writer thread
    def _run(self) -> None:
        period = 1.0 / self.settings.command_hz
        deadline = time.monotonic()
        try:
            while not self._stop.is_set():
                deadline += period
                pause = deadline - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                elif pause < -period:  # a tick was missed (descheduled): skip it rather than send a burst of
                    deadline = time.monotonic()  # repeats, so the gaps at the robot stay near the period
                self._read_states()
                msg = self._compose(time.monotonic())
                if msg is not None:
                    self._writer.write(msg)
                    with self._lock:
                        self.sent += 1
                        self._send_times.append((time.monotonic(), self._kind == "damp"))
        except BaseException as exc:  # reported by advance(), which ends the robot node
            self._error = exc

    def _read_states(self) -> None:
        newest = None
        for sample in self._reader.take(8):
            if isinstance(sample, LowState_):
                newest = sample
        if newest is not None:
            with self._lock:
                self._state, self._state_time = newest, time.monotonic()

    def _compose(self, now: float) -> LowCmd_ | None:
        """This tick's command: None until a LowState told mode_machine."""
        with self._lock:
            if self._state is None:
                return None
            machine, measured = self._state.mode_machine, self._state.motor_state
            silent = now - self._state_time > self.settings.timeout_s
            if self._kind == "run" and (now - self._last_command > self.settings.timeout_s or silent):
                self._kind = "damp"
                self._latched = True
                self.watchdog_damps += 1
            kind, target = self._kind, self._target
        kp = self._kp_list
        if kind == "hold":
            if self._hold is None:
                self._hold = (now, np.array([measured[i].q for i in self.motors]))
            start, origin = self._hold
            ratio = min(1.0, (now - start) / self.settings.ramp_s) if self.settings.ramp_s > 0 else 1.0
            target = origin + ratio * (self.default - origin)
        elif kind == "damp":
            kp = self._zero_kp
        # one message, made once and refilled each tick: the loop allocates no message objects
        msg = self._msg
        msg.mode_machine = machine
        q = target.tolist() if kind != "damp" else [measured[i].q for i in self.motors]
        for cmd, qi, kpi in zip(self._driven, q, kp, strict=True):
            cmd.q, cmd.kp = qi, kpi
        return signed(msg)
