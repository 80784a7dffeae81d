"""The policy node: robot state and the newest latent in, joint-target command out, once per state.

It builds the actor's observation from the contract's layout (`ObservationBuilder`), runs the exported policy
(ONNX Runtime), refuses an action that is not finite or outside [−1, 1] (the policy's tanh range: anything
else is a broken network, not a command) and a target the safety check refuses (the rate limit against its
last command only while the robot, as its state says, is in RUN: in HOLD, RAMP and DAMP the robot ramps onto
the target itself), and sends nothing then: the robot's watchdog takes over. Without a live latent (the source
or encoder died or stalled) it sends nothing either.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from ufo_core.deploy.contract import LATENT_INPUT, Contract
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.observation import ObservationBuilder
from ufo_core.deploy.safety import Mode, SafetyLimits, screen_command
from ufo_core.deploy.wire import Message, MsgType

Policy = Callable[[Mapping[str, np.ndarray], np.ndarray], np.ndarray]
ACTION_TOLERANCE = 1e-6


def load_policy(export_dir: str | Path, threads: int = 1) -> Policy:
    """The export's policy as a function (observation dict, z) → action, on ONNX Runtime."""
    from ufo_core.deploy.onnx_policy import load_export

    return load_export(export_dir, None, threads=threads).act


class PolicyNode(Node):
    name = "policy"

    def __init__(self, graph: Graph, timing: Timing, contract: Contract, policy: Callable[[], Policy],
                 limits: SafetyLimits, *, verify: Callable[[], object] | None = None):
        super().__init__(graph, timing)
        self.contract, self.make_policy, self.limits, self.verify = contract, policy, limits, verify
        self.keys = tuple(p.name for p in contract.policy.inputs if p.name != LATENT_INPUT)
        self.sent = 0

    def setup(self) -> None:
        t = self.timing
        self.limits.check()
        if self.verify is not None:
            self.verify()  # the export against the robot's model: gains, clip, rates (ContractError)
        self.policy = self.make_policy()
        self.obs = ObservationBuilder(self.contract)
        self.out = Publisher(self.graph.command)
        self.states = Subscriber("policy ← state", self.graph.state, MsgType.STATE, self.faults,
                                 timeout_s=t.timeout_s, max_age_s=t.max_age_s)
        self.latents = Subscriber("policy ← latent", self.graph.latent, MsgType.LATENT, self.faults,
                                  timeout_s=t.timeout_s, max_age_s=None if t.lockstep else t.max_age_s)
        self.z: dict[int, np.ndarray] = {}  # by step (lockstep) or just the newest (real time, key −1)
        self.acted_step: int | None = None
        self.last_command: np.ndarray | None = None
        self.last_target: np.ndarray | None = None
        self.pending: Message | None = None
        self.latent_was_alive = False

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        return [("command", self.out, "robot")]

    def teardown(self) -> None:
        for sock in (self.out, self.states, self.latents):
            sock.close()

    def step(self) -> None:
        for msg in self.latents.poll():
            self._on_latent(msg)
        for msg in self.states.poll(0.002):
            self.pending = msg
        if self.pending is not None and self._act(self.pending):
            self.pending = None
        elif self.pending is not None and not self.timing.lockstep:
            self.pending = None  # real time: a state without a live latent is skipped, the next one is newer

    def _on_latent(self, msg: Message) -> None:
        if len(msg.arrays) != 1 or msg.arrays[0].shape != (self.contract.latent.dim,) \
                or not np.isfinite(msg.arrays[0]).all():
            self.faults.add("policy: invalid latent", f"arrays {[a.shape for a in msg.arrays]}")
            return
        if self.timing.lockstep:
            self.z[msg.ref] = msg.arrays[0]
            for old in [k for k in self.z if k < msg.ref - 50]:
                del self.z[old]
        else:
            self.z[-1] = msg.arrays[0]

    def _act(self, msg: Message) -> bool:
        """Answer state `msg`; False if its latent is not there (yet)."""
        start = msg.extra.get("arrival", time.monotonic())
        if len(msg.arrays) != 6:
            self.faults.add("policy: invalid state", f"{len(msg.arrays)} arrays, expected 6")
            return True
        joint_pos, joint_vel, root_quat, base_ang_vel, _root_pos, clock = msg.arrays
        step = int(clock[1])
        if self.timing.lockstep and step == self.acted_step:  # the robot repeated the state: same answer
            if self.last_command is not None:
                self.out.send(MsgType.COMMAND, [self.last_command], ref=msg.seq)
            return True
        if self.timing.lockstep:
            z = self.z.get(step)
            if z is None:
                return False
        else:
            alive = self.latents.alive()
            if alive != self.latent_was_alive and self.latents.last_valid is not None:
                if not alive:
                    self.faults.add("policy: latent timeout", "no live latent: sending no commands")
                self.latent_was_alive = alive
            if not alive:
                return False
            z = self.z[-1]
        finite = all(np.isfinite(a).all() for a in (joint_pos, joint_vel, root_quat, base_ang_vel))
        if not finite:
            self.faults.add("policy: invalid state", "non-finite values")
            return True
        obs = self.obs.robot(joint_pos, joint_vel, root_quat, base_ang_vel, self.keys)
        self.acted_step = step
        action = np.asarray(self.policy(obs, z.astype(np.float32)), dtype=np.float64)
        if action.shape != (len(self.contract.robot.joint_names),) or not np.isfinite(action).all() \
                or np.abs(action).max() > 1.0 + ACTION_TOLERANCE:
            self.faults.add("policy: invalid action", f"shape {action.shape}, finite {np.isfinite(action).all()}, "
                            f"max |a| {np.abs(action).max() if action.size else 0:.3g}")
            self.last_command = None
            return True
        processed = np.clip(action, -1.0, 1.0) * self.contract.action.clip
        # the rate limit holds between commands the robot runs; elsewhere (HOLD, RAMP, DAMP) the robot ramps
        running = int(clock[0]) == Mode.RUN
        target, reason = screen_command(self.contract.joint_targets(action), self.limits,
                                        self.last_target if running else None)
        if reason is not None:
            self.faults.add("policy: invalid command", reason)
            self.last_command = None
            return True
        self.out.send(MsgType.COMMAND, [target], ref=msg.seq)
        self.obs.set_action(processed)
        self.last_command = self.last_target = target
        self.sent += 1
        self.record_processing(time.monotonic() - start)
        return True

    def status(self) -> dict:
        m = self.states.meter
        return {"rate_hz": m.rate(), "gap_p99_ms": m.gap_ms(99),
                "latency_ms": {"p50": m.latency_ms(50), "p99": m.latency_ms(99)},
                "latent_hz": self.latents.meter.rate(), "sent": self.sent}
