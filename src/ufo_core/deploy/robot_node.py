"""The robot node: the only node that drives the robot backend. It publishes the robot's state once per
control step, checks every command (`ufo_core.deploy.safety`) before the backend gets it, watches the command
link and the robot's state, ramps onto targets instead of jumping, and obeys control messages (e-stop; release
and push when signed with the run's key, `ufo_core.deploy.control`).

Real time: the node ticks at the physics rate against absolute deadlines; the newest valid command is applied
as soon as it arrives, between ticks. Modes (`safety.Mode`): HOLD ramps from the measured pose to the default
pose over `ramp_s` and holds it; once that ramp has ended and a valid command came, RAMP moves from there onto
the policy's newest target (over `ramp_s`, longer where `ramp_rate` rad/s per joint would be exceeded;
`safety.Ramp`), then RUN sends the policy's targets. A command timeout, invalid commands or a silent robot
state damp (DAMP); recovery needs `recover_after` consecutive valid commands and a fresh state, and goes through
RAMP from the measured pose. A robot state silent for `Timing.robot_lost_s` e-stops and ends the node with an
error (`ufo deploy` exits non-zero).

Lockstep (tests, `--lockstep`): after publishing a state the node waits for the command answering it, then runs
the control step's ticks; the result is deterministic (no timing enters it, so there are no ramps: the first
command must be within the rate limit of the measured pose) and equals an in-process rollout, but it is not
real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ufo_core.deploy.control import refusal
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.safety import RAMP_RATE, RAMP_S, Mode, Ramp, SafetyLimits, screen_command
from ufo_core.deploy.sim_robot import Backend
from ufo_core.deploy.wire import Message, MsgType
from ufo_core.errors import UfoError

#: A lockstep robot republishes its state (new seq, same step) this often while it waits, so that a
#: subscriber that joined late still sees one.
LOCKSTEP_REPEAT_S = 0.05


class RobotLost(UfoError):
    """The robot's state stayed silent past `--robot-lost-s`: the robot node e-stopped it and ended."""


class RobotNode(Node):
    name = "robot"

    def __init__(self, graph: Graph, timing: Timing, backend: Callable[[], Backend], limits: SafetyLimits, *,
                 key: bytes, verify: Callable[[], object] | None = None, ramp_s: float = RAMP_S,
                 ramp_rate: float = RAMP_RATE, recover_after: int = 5):
        super().__init__(graph, timing)
        self.make_backend, self.limits, self.recover_after = backend, limits, recover_after
        self.key, self.verify, self.ramp_s, self.ramp_rate = key, verify, ramp_s, ramp_rate
        self.mode = Mode.HOLD
        self.modes: list[tuple[float, Mode]] = [(time.monotonic(), Mode.HOLD)]  # every mode change
        self.step_index = 0
        self.backend: Backend | None = None

    def setup(self) -> None:
        t = self.timing
        self.limits.check()
        if self.verify is not None:
            self.verify()  # the export against the robot's model: gains, clip, rates (ContractError)
        self.backend = self.make_backend()
        self.out = Publisher(self.graph.state)
        self.commands = Subscriber("robot ← command", self.graph.command, MsgType.COMMAND, self.faults,
                                   timeout_s=t.timeout_s, max_age_s=t.max_age_s)
        self.control = Subscriber("robot ← control", self._control_addresses(), MsgType.CONTROL, self.faults,
                                  timeout_s=float("inf"), bind=True)
        self.last_target: np.ndarray | None = None
        self.goal: np.ndarray | None = None  # the policy's newest valid target (what RAMP moves onto)
        self.ramp: Ramp | None = None
        self.last_good = 0.0
        self.streak = 0
        self.lost_since: float | None = None
        self.state_seqs: set[int] = set()  # seqs of the states published for the current step

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        return [("state", self.out, "policy")]

    def _control_addresses(self) -> list[str]:
        """Where the control port is bound: loopback, and `control_bind` too (`--control-host`); a wildcard
        address covers loopback itself."""
        bind = self.graph.control_bind
        if bind is None:
            return [self.graph.control]
        return [bind] if bind.startswith(("tcp://0.0.0.0:", "tcp://*:")) else [self.graph.control, bind]

    def begin(self) -> None:
        self.deadline = time.monotonic()
        self.modes = [(self.deadline, Mode.HOLD)]
        if not self.timing.lockstep:
            self.ramp = self._ramp_from(self.backend.state()["joint_pos"])

    def teardown(self) -> None:
        self.backend.damp()  # however the node ends (stop, SIGTERM, a dead parent, a lost robot)
        for sock in (self.out, self.commands, self.control):
            sock.close()
        self.backend.close()

    def _ramp_from(self, origin: np.ndarray) -> Ramp:
        return Ramp(self.limits.clamp(origin), time.monotonic(), duration_s=self.ramp_s, rate=self.ramp_rate)

    # ------------------------------------------------------------------ the loop
    def step(self) -> None:
        self._publish_state()
        if self.timing.lockstep:
            self._wait_for_command()
        for _ in range(self.backend.decimation):
            if not self.timing.lockstep:
                self._sleep_until_tick()
                self._poll()
                self._watch_state()
                self._drive()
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
        if self.lost_since is not None:
            return  # a frozen state must not be acted on: the policy gets none and sends nothing
        self.state_seqs = {self._send_state()}

    def _send_state(self) -> int:
        s = self.backend.state()
        return self.out.send(MsgType.STATE, [s["joint_pos"], s["joint_vel"], s["root_quat"], s["base_ang_vel"],
                                             s["root_pos"], np.array([float(self.mode), float(self.step_index)])])

    def _wait_for_command(self) -> None:
        start = repeat = time.monotonic()
        answered = False
        while not answered:
            answered = self._poll(timeout_s=0.005)
            now = time.monotonic()
            if self.mode == Mode.ESTOP or now - start > self.timing.lockstep_timeout_s:
                break
            if now - repeat > LOCKSTEP_REPEAT_S:
                self.state_seqs.add(self._send_state())
                repeat = now
        if not answered and self.mode not in (Mode.ESTOP, Mode.DAMP):
            self.faults.add("robot: command timeout", f"no command for lockstep step {self.step_index}")
            self._set_mode(Mode.DAMP)
        self.last_good = time.monotonic()  # lockstep time is the steps', not the wall clock's

    def _poll(self, timeout_s: float = 0.0) -> bool:
        """Handle waiting control and command messages; True if a valid command for this step arrived."""
        for msg in self.control.poll():
            self._on_control(msg)
        answered = False
        for msg in self.commands.poll(timeout_s):
            answered |= self._on_command(msg)
        return answered

    def _watch_state(self) -> None:
        """A backend that damped by itself is followed into DAMP. A robot state older than the link timeout is
        a lost robot: damp, stop publishing states, and past `robot_lost_s` e-stop and end."""
        if self.mode in (Mode.RUN, Mode.RAMP) and self.backend.self_damped():
            # the backend's own watchdog damped (this loop stalled past the timeout): it ignores targets until
            # this node damps too, then recovery ramps from the measured pose
            self.faults.add("robot: backend damped", "the backend's watchdog damped the robot (this node was "
                            "late): damping, then ramping from the measured pose")
            self._set_mode(Mode.DAMP)
        age = self.backend.state_age_s()
        now = time.monotonic()
        if age <= self.timing.timeout_s:
            if self.lost_since is not None:
                self.faults.add("robot: state back", f"after {1000 * (now - self.lost_since):.0f} ms; damping "
                                "until commands resume, then ramping")
                self.lost_since = None
            return
        if self.lost_since is None:
            self.lost_since = now - age
            self.faults.add("robot: state lost", f"no robot state for {1000 * age:.0f} ms: damping "
                            f"(e-stop after {self.timing.robot_lost_s:g} s; --robot-lost-s changes it)")
            if self.mode != Mode.ESTOP:
                self._set_mode(Mode.DAMP)
        if age > self.timing.robot_lost_s:  # e-stopped already or not: the run ends
            self.faults.add("robot: lost", f"no robot state for {age:.1f} s: e-stop, ending the run")
            if self.mode != Mode.ESTOP:
                self._set_mode(Mode.ESTOP)
            raise RobotLost(f"no robot state for {age:.1f} s (--robot-lost-s {self.timing.robot_lost_s:g}): the "
                            "robot was e-stopped; check its power, network cable and --interface")

    def _drive(self) -> None:
        """HOLD and RAMP: the ramped target, every tick; RAMP becomes RUN once on the policy's target."""
        if self.mode == Mode.HOLD:
            self.backend.command(self.ramp.at(self.limits.clamp(self.default_pos), time.monotonic()))
            if self.ramp.done and self.goal is not None:
                self._set_mode(Mode.RAMP)
                self.ramp = self._ramp_from(self.ramp.current)
        if self.mode == Mode.RAMP:
            target = self.ramp.at(self.goal, time.monotonic())
            self.backend.command(target)
            if self.ramp.done:
                self.last_target = target
                self._set_mode(Mode.RUN)

    @property
    def default_pos(self) -> np.ndarray:
        return self.backend.default_pos

    def _watchdog(self) -> None:
        if self.timing.lockstep or self.mode not in (Mode.RUN, Mode.RAMP):
            return
        silent = time.monotonic() - self.last_good
        if silent > self.timing.timeout_s:
            self.faults.add("robot: command timeout", f"no valid command for {1000 * silent:.0f} ms: damping "
                            "(--timeout-ms changes the limit)")
            self._set_mode(Mode.DAMP)

    # ------------------------------------------------------------------ messages
    def _on_command(self, msg: Message) -> bool:
        if len(msg.arrays) != 1:
            self.faults.add("robot: invalid command", f"{len(msg.arrays)} arrays, expected 1")
            self.streak = 0
            return False
        (raw,) = msg.arrays
        if self.timing.lockstep and msg.ref not in self.state_seqs:
            self.faults.add("robot: stale command", f"answers state {msg.ref}, not this step's")
            return False
        if self.timing.lockstep:
            reference = self.last_target if self.mode == Mode.RUN else self.backend.state()["joint_pos"]
        else:
            reference = self.last_target if self.mode == Mode.RUN else None  # elsewhere the ramp limits the rate
        target, reason = screen_command(raw, self.limits, reference)
        if reason is not None:
            self.faults.add("robot: invalid command", reason)
            self.streak = 0
            return False
        self.last_good = time.monotonic()
        self.streak += 1
        self.goal = target
        if self.mode == Mode.DAMP and self.streak >= self.recover_after and self.lost_since is None:
            if self.timing.lockstep:
                self._set_mode(Mode.RUN)
            else:
                self._set_mode(Mode.RAMP)
                self.ramp = self._ramp_from(self.backend.state()["joint_pos"])
        elif self.mode == Mode.HOLD and self.timing.lockstep:
            self._set_mode(Mode.RUN)
        if self.mode == Mode.RUN:
            self.backend.command(target)
            self.last_target = target
            self.record_processing(time.monotonic() - msg.extra["arrival"])
        return True

    def _on_control(self, msg: Message) -> None:
        why = refusal(self.key, msg.text)
        if why is not None:
            self.faults.add("robot: invalid control", why)
            return
        op = msg.text["op"]
        if op == "estop":
            if self.mode != Mode.ESTOP:
                by = str(msg.text.get("by", "a control message"))[:80]
                self.faults.add("robot: e-stop", f"from {by}")
                self._set_mode(Mode.ESTOP)
        elif op == "release":
            if self.mode == Mode.ESTOP:
                self._set_mode(Mode.DAMP)
        elif op == "push":
            try:
                self.backend.push(np.asarray(msg.text.get("lin_vel", [0, 0, 0]), dtype=np.float64),
                                  np.asarray(msg.text.get("ang_vel", [0, 0, 0]), dtype=np.float64))
            except ValueError as exc:
                self.faults.add("robot: invalid control", f"push: {exc}")

    def _set_mode(self, mode: Mode) -> None:
        if mode in (Mode.DAMP, Mode.ESTOP):
            self.backend.damp()
            self.last_target = None
        self.streak = 0
        self.mode = mode
        self.modes.append((time.monotonic(), mode))

    def status(self) -> dict:
        m = self.commands.meter
        return {"mode": self.mode.name, "step": self.step_index, "rate_hz": m.rate(), "gap_p99_ms": m.gap_ms(99),
                "latency_ms": {"p50": m.latency_ms(50), "p99": m.latency_ms(99)}, "backend": self.backend.status()}
