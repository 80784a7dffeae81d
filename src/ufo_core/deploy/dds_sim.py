"""A simulated robot that speaks Unitree's low-level DDS interface, so that the `unitree` backend can be run
end to end without hardware (`ufo deploy --target sim --transport dds`, and the tests, on loopback).

It does what the robot's low-level side does, as far as a controller can see: it subscribes to `rt/lowcmd`,
checks every command's CRC and `mode_machine` (a command that fails is counted and never applied, as the robot
ignores it), applies the newest valid command's per-motor PD (`q`, `dq`, `kp`, `kd`, `tau`; motor mode 0 is
off) to the MuJoCo sim robot at its physics rate in real time, and publishes `rt/lowstate` after every
physics step with its CRC. Until the first valid command it holds the default pose (the sim robot's HOLD);
when commands stop it keeps applying the last one, as a motor driver keeps its setpoint.

What a controller reads is the robot's: joints by motor index, the IMU (the root's orientation and its
angular velocity in the root frame; the accelerometer is gravity alone, without the root's acceleration) and
`tick` (ms of simulated time). Commands are received on their own thread, so their arrival times (the command
rate and jitter in the status message) are measured when they arrive, not at the next physics step.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ufo_core.deploy.dds import COMMAND_READER_QOS, LOOPBACK, STATE_WRITER_QOS, close, participant
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.observation import quat_rotate_inverse
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.deploy.unitree import MOTOR_ON, motor_indices
from ufo_core.deploy.unitree_hg import LOWCMD_TOPIC, LOWSTATE_TOPIC, LowCmd_, LowState_, MotorState_, crc_ok, signed

#: The machine mode this robot reports (and requires in every command); a real G1 reports its own.
SIM_MODE_MACHINE = 5
GRAVITY = np.array([0.0, 0.0, 9.81])


def _rpy(quat: np.ndarray) -> list[float]:
    w, x, y, z = quat
    return [float(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))),
            float(np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))),
            float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))]


class DdsSimRobot(Node):
    """The sim robot behind `rt/lowcmd` / `rt/lowstate` (see the module docstring)."""

    name = "dds-sim"
    waits_for_go = False  # a robot publishes its state from power-on: the unitree backend waits for it

    def __init__(self, graph: Graph, timing: Timing, sim: Callable[[], SimRobot], *, domain_id: int,
                 interface: str | None = LOOPBACK, mode_machine: int = SIM_MODE_MACHINE):
        super().__init__(graph, timing)
        self.make_sim, self.domain_id, self.interface = sim, domain_id, interface
        self.mode_machine = mode_machine

    def setup(self) -> None:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.sim = self.make_sim()
        self.motors = motor_indices(self.sim.model.contract, self.sim.model.motor_order)
        self.dp = participant(self.domain_id, self.interface)
        self.cmd_topic = Topic(self.dp, LOWCMD_TOPIC, LowCmd_)
        self.state_topic = Topic(self.dp, LOWSTATE_TOPIC, LowState_)
        self.reader = DataReader(self.dp, self.cmd_topic, COMMAND_READER_QOS)
        self.writer = DataWriter(self.dp, self.state_topic, STATE_WRITER_QOS)
        self.waitset = WaitSet(self.dp)
        self.condition = ReadCondition(self.reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        self.waitset.attach(self.condition)
        self.lock = threading.Lock()
        self.newest: LowCmd_ | None = None  # the newest valid command not yet applied
        self.accepted = self.bad_crc = self.bad_mode = self.published = 0
        # Send times of valid commands (the writer's DDS source timestamps, s): the command rate is judged on
        # them, because this process's receive thread may be woken late and take a burst of samples at once.
        self.sent: deque[float] = deque(maxlen=1000)
        self.last_gains: dict[str, list[float]] = {}  # Kp and Kd of the newest valid command (contract order)
        self.damping = False  # whether the newest valid command is a damping one (Kp 0 on every motor)
        self.damp_since: float | None = None  # arrival of the first damping command after PD ones
        self.pd_since: float | None = None  # arrival of the first PD command after damping ones
        self.stop_receiving = threading.Event()
        self.receiver = threading.Thread(target=self._receive, name="dds-sim-lowcmd", daemon=True)
        self.receiver.start()
        self.tick = 0

    def begin(self) -> None:
        self.deadline = time.monotonic()

    def teardown(self) -> None:
        self.stop_receiving.set()
        self.receiver.join(1.0)
        self.waitset.detach(self.condition)
        close(self.condition, self.waitset, self.reader, self.writer, self.state_topic, self.cmd_topic, self.dp)

    # ------------------------------------------------------------------ commands in
    def _receive(self) -> None:
        from cyclonedds.util import duration

        while not self.stop_receiving.is_set():
            if not self.waitset.wait(duration(milliseconds=20)):
                continue
            for msg in self.reader.take(64):
                if isinstance(msg, LowCmd_):  # not the "writer gone" notices DDS also delivers
                    self._check(msg, time.monotonic(), msg.sample_info.source_timestamp * 1e-9)

    def _check(self, msg: LowCmd_, arrival: float, sent: float) -> None:
        if not crc_ok(msg):
            with self.lock:
                self.bad_crc += 1
            self.faults.add("dds-sim: bad CRC", f"crc {msg.crc:#010x}: command ignored")
            return
        if msg.mode_machine != self.mode_machine:
            with self.lock:
                self.bad_mode += 1
            self.faults.add("dds-sim: wrong mode_machine", f"{msg.mode_machine}, the robot's is {self.mode_machine}: "
                            "command ignored")
            return
        kp, kd = [msg.motor_cmd[i].kp for i in self.motors], [msg.motor_cmd[i].kd for i in self.motors]
        damping = not any(kp)
        with self.lock:
            self.last_gains = {"kp": kp, "kd": kd}
            self.accepted += 1
            self.sent.append(sent)
            self.newest = msg
            if damping and not self.damping:
                self.damp_since = arrival
            elif not damping and self.damping:
                self.pd_since = arrival
            self.damping = damping

    # ------------------------------------------------------------------ the physics loop
    def step(self) -> None:
        self.deadline += self.sim.tick_s
        pause = self.deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        elif pause < -0.1:
            self.faults.add("dds-sim: overrun", f"{-1000 * pause:.0f} ms behind real time")
            self.deadline = time.monotonic()
        with self.lock:
            msg, self.newest = self.newest, None
        if msg is not None:
            self._apply(msg)
        self.sim.advance()
        self.tick += 1
        self._publish()

    def _apply(self, msg: LowCmd_) -> None:
        cmds = [msg.motor_cmd[i] for i in self.motors]
        on = np.array([m.mode == MOTOR_ON for m in cmds])
        values = np.array([(m.q, m.dq, m.kp, m.kd, m.tau) for m in cmds], dtype=np.float64)
        values[~on, 2:] = 0.0  # a motor that is off exerts nothing
        q, dq, kp, kd, tau = values.T
        self.sim.apply_pd(q, dq, kp, kd, tau)

    def _publish(self) -> None:
        s, d = self.sim.state(), self.sim.data
        force = d.actuator_force[self.sim.model.actuators]
        state = LowState_(mode_machine=self.mode_machine, tick=int(1000 * d.time) & 0xFFFFFFFF)
        imu = state.imu_state
        imu.quaternion = s["root_quat"].tolist()
        imu.gyroscope = s["base_ang_vel"].tolist()
        imu.accelerometer = quat_rotate_inverse(s["root_quat"], GRAVITY).tolist()
        imu.rpy = _rpy(s["root_quat"])
        for i, q, dq, tau in zip(self.motors.tolist(), s["joint_pos"].tolist(), s["joint_vel"].tolist(),
                                 force.tolist(), strict=True):
            state.motor_state[i] = MotorState_(mode=MOTOR_ON, q=q, dq=dq, tau_est=tau)
        self.writer.write(signed(state))
        self.published += 1

    def status(self) -> dict[str, Any]:
        with self.lock:
            gaps = 1000.0 * np.diff(np.asarray(self.sent))
            counts = {"accepted": self.accepted, "bad_crc": self.bad_crc, "bad_mode_machine": self.bad_mode}
            damping, damp_since, pd_since, last = self.damping, self.damp_since, self.pd_since, self.last_gains
        pct = {f"p{q}": float(np.percentile(gaps, q)) for q in (1, 10, 50, 90, 99)} if gaps.size else {}
        return {"rate_hz": 1000.0 / pct["p50"] if pct else 0.0, "gap_ms": pct, "commands": counts,
                "damping": damping, "last": last, "damp_since": damp_since, "pd_since": pd_since,
                "lowstate_sent": self.published, "sim_time": float(self.sim.data.time)}
