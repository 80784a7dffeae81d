"""The robot node: the only node that drives the robot backend. It publishes the robot's state once per
control step, checks every command (`ufo_core.deploy.safety`) before the backend gets it, watches the command
link, and obeys control messages (e-stop, release, push).

Real time: the backend ticks at its own rate (200 Hz physics for the sim) against absolute deadlines; the
newest valid command is applied as soon as it arrives, between ticks. Lockstep (tests, `--lockstep`): after
publishing a state the node waits for the command answering it, then runs the control step's ticks; the
result is deterministic (no timing enters it) and equals an in-process rollout, but it is not real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.safety import Mode, SafetyLimits, check_command
from ufo_core.deploy.sim_robot import Backend
from ufo_core.deploy.wire import Message, MsgType

#: A lockstep robot republishes its state (new seq, same step) this often while it waits, so that a
#: subscriber that joined late still sees one.
LOCKSTEP_REPEAT_S = 0.05


class RobotNode(Node):
    name = "robot"

    def __init__(self, graph: Graph, timing: Timing, backend: Callable[[], Backend], limits: SafetyLimits, *,
                 recover_after: int = 5):
        super().__init__(graph, timing)
        self.make_backend, self.limits, self.recover_after = backend, limits, recover_after
        self.mode = Mode.HOLD
        self.modes: list[tuple[float, Mode]] = [(time.monotonic(), Mode.HOLD)]  # every mode change
        self.step_index = 0
        self.backend: Backend | None = None

    def setup(self) -> None:
        t = self.timing
        self.backend = self.make_backend()
        self.out = Publisher(self.graph.state)
        self.commands = Subscriber("robot ← command", self.graph.command, MsgType.COMMAND, self.faults,
                                   timeout_s=t.timeout_s, max_age_s=t.max_age_s)
        self.control = Subscriber("robot ← control", self.graph.control, MsgType.CONTROL, self.faults,
                                  timeout_s=float("inf"), bind=True)
        self.last_target: np.ndarray | None = None
        self.last_good = 0.0
        self.streak = 0
        self.state_seqs: set[int] = set()  # seqs of the states published for the current step

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        return [("state", self.out, "policy")]

    def begin(self) -> None:
        self.deadline = time.monotonic()

    def teardown(self) -> None:
        for sock in (self.out, self.commands, self.control):
            sock.close()
        self.backend.close()

    # ------------------------------------------------------------------ the loop
    def step(self) -> None:
        self._publish_state()
        if self.timing.lockstep:
            self._wait_for_command()
        for _ in range(self.backend.decimation):
            if not self.timing.lockstep:
                self._sleep_until_tick()
                self._poll()
            self._watchdog()
            self.backend.advance()
        self.step_index += 1

    def _sleep_until_tick(self) -> None:
        self.deadline += self.backend.tick_s
        now = time.monotonic()
        if self.deadline - now > 0:
            time.sleep(self.deadline - now)
        elif now - self.deadline > 0.1:
            self.faults.add("robot: overrun", f"{1000 * (now - self.deadline):.0f} ms behind real time")
            self.deadline = now

    def _publish_state(self) -> None:
        s = self.backend.state()
        seq = self.out.send(MsgType.STATE, [s["joint_pos"], s["joint_vel"], s["root_quat"], s["base_ang_vel"],
                                            s["root_pos"], np.array([float(self.mode), float(self.step_index)])])
        self.state_seqs = {seq}

    def _wait_for_command(self) -> None:
        start = repeat = time.monotonic()
        answered = False
        while not answered:
            answered = self._poll(timeout_s=0.005)
            now = time.monotonic()
            if self.mode == Mode.ESTOP or now - start > self.timing.lockstep_timeout_s:
                break
            if now - repeat > LOCKSTEP_REPEAT_S:
                self._republish()
                repeat = now
        if not answered and self.mode not in (Mode.ESTOP, Mode.DAMP):
            self.faults.add("robot: command timeout", f"no command for lockstep step {self.step_index}")
            self._set_mode(Mode.DAMP)
        self.last_good = time.monotonic()  # lockstep time is the steps', not the wall clock's

    def _republish(self) -> None:
        s = self.backend.state()
        seq = self.out.send(MsgType.STATE, [s["joint_pos"], s["joint_vel"], s["root_quat"], s["base_ang_vel"],
                                            s["root_pos"], np.array([float(self.mode), float(self.step_index)])])
        self.state_seqs.add(seq)

    def _poll(self, timeout_s: float = 0.0) -> bool:
        """Handle waiting control and command messages; True if a valid command for this step arrived."""
        for msg in self.control.poll():
            self._on_control(msg)
        answered = False
        for msg in self.commands.poll(timeout_s):
            answered |= self._on_command(msg)
        return answered

    def _watchdog(self) -> None:
        if self.timing.lockstep or self.mode != Mode.RUN:
            return
        silent = time.monotonic() - self.last_good
        if silent > self.timing.timeout_s:
            self.faults.add("robot: command timeout", f"no valid command for {1000 * silent:.0f} ms: damping")
            self._set_mode(Mode.DAMP)

    # ------------------------------------------------------------------ messages
    def _on_command(self, msg: Message) -> bool:
        if len(msg.arrays) != 1:
            self.faults.add("robot: invalid command", f"{len(msg.arrays)} arrays, expected 1")
            self.streak = 0
            return False
        (target,) = msg.arrays
        if self.timing.lockstep and msg.ref not in self.state_seqs:
            self.faults.add("robot: stale command", f"answers state {msg.ref}, not this step's")
            return False
        reference = self.last_target if self.mode == Mode.RUN else self.backend.state()["joint_pos"]
        reason = check_command(target, self.limits, reference)
        if reason is not None:
            self.faults.add("robot: invalid command", reason)
            self.streak = 0
            return False
        self.last_good = time.monotonic()
        self.streak += 1
        if self.mode == Mode.HOLD or (self.mode == Mode.DAMP and self.streak >= self.recover_after):
            self._set_mode(Mode.RUN)
        if self.mode == Mode.RUN:
            self.backend.command(target)
            self.last_target = target
            self.record_processing(time.monotonic() - msg.extra["arrival"])
        return True

    def _on_control(self, msg: Message) -> None:
        op = (msg.text or {}).get("op")
        if op == "estop":
            if self.mode != Mode.ESTOP:
                self.faults.add("robot: e-stop", f"from {(msg.text or {}).get('by', 'a control message')}")
                self._set_mode(Mode.ESTOP)
        elif op == "release":
            if self.mode == Mode.ESTOP:
                self._set_mode(Mode.DAMP)
        elif op == "push":
            try:
                lin = np.asarray(msg.text.get("lin_vel", [0, 0, 0]), dtype=np.float64).reshape(3)
                ang = np.asarray(msg.text.get("ang_vel", [0, 0, 0]), dtype=np.float64).reshape(3)
                self.backend.push(lin, ang)
            except (TypeError, ValueError) as exc:
                self.faults.add("robot: invalid control", f"push {msg.text}: {exc}")
        else:
            self.faults.add("robot: invalid control", f"unknown op {op!r}")

    def _set_mode(self, mode: Mode) -> None:
        if mode in (Mode.DAMP, Mode.ESTOP):
            self.backend.damp()
            self.last_target = None
        self.streak = 0
        self.mode = mode
        self.modes.append((time.monotonic(), mode))

    def status(self) -> dict:
        m = self.commands.meter
        return {"mode": self.mode.name, "step": self.step_index, "rate_hz": m.rate(),
                "latency_ms": {"p50": m.latency_ms(50), "p99": m.latency_ms(99)}, "backend": self.backend.status()}
