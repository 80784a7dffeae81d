"""Assembling and running the node graph of `ufo deploy`:

    source ──FRAME──▶ encoder ──LATENT──▶ policy ──COMMAND──▶ robot (safety filter ▶ backend)
                                            ▲                   │
                                            └──────STATE────────┘
    keyboard / tools ──CONTROL (e-stop, release, push)──▶ robot
    every node ──STATUS──▶ supervisor (status line)

Each node runs in its own process (`processes=True`, what `ufo deploy` does: a stalled or crashed node
cannot stall the others) or in a thread of this one (tests). `Runtime.start` returns once every node is up and
every link has its subscriber (the start-up handshake, `ufo_core.deploy.node`), then lets them stream; a node
that does not come up within the start timeout is named in the error.

The robot node drives one backend: the MuJoCo sim robot in its own memory (`--target sim`), or the `unitree`
backend over DDS, either to a real robot (`--target unitree`) or to the DDS-speaking sim robot, an extra node,
on loopback (`--target sim --transport dds`).
"""

from __future__ import annotations

import functools
import math
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ufo_core.deploy import control
from ufo_core.deploy.contract import CONTRACT_FILE, Contract
from ufo_core.deploy.encoder_node import EncoderNode, load_encoder
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.motion_file import read_frames, read_poses
from ufo_core.deploy.node import HEARTBEAT_EVERY_S, Graph, Node, Startup, Timing
from ufo_core.deploy.policy_node import PolicyNode, load_policy
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.robot_node import RobotNode
from ufo_core.deploy.safety import MAX_TARGET_STEP, RAMP_RATE, RAMP_S, SafetyLimits, check_option
from ufo_core.deploy.sim_robot import Backend, SimRobot
from ufo_core.deploy.source import SourceError, SourceNode, goal_frames, motion_frames
from ufo_core.deploy.wire import MsgType
from ufo_core.errors import UfoError

#: How long `Runtime.start` waits for every node to come up (spawning a process and loading ONNX Runtime and
#: MuJoCo takes seconds; a loaded machine may take several times longer).
START_TIMEOUT_S = 60.0
TARGETS, TRANSPORTS = ("sim", "unitree"), ("direct", "dds")


class StartupError(UfoError):
    """A node of the deploy graph did not come up: it failed, ended, or waits for a peer that never came."""


@dataclass(frozen=True)
class DeployConfig:
    export: Path
    model: Path  # the deploy model bundle (`ufo_core.deploy.prepare`)
    source: str  # file:MOTION | goal:POSES | teleop:ADDRESS
    graph: Graph = field(default_factory=Graph.tcp)
    timing: Timing = field(default_factory=Timing)
    max_step: float = MAX_TARGET_STEP
    limit_margin: float = 0.0  # targets are clamped to the joint range ± this
    clamp: bool = True  # False: targets up to the policy's reach are sent unclamped (--no-clamp)
    ramp_s: float = RAMP_S
    ramp_rate: float = RAMP_RATE
    fps: float | None = None  # of a motion file that states no rate of its own (--fps)
    goal_hold_s: float = 3.0
    loop: bool = False
    record: bool = False  # the sim robot keeps what it receives (tests)
    target: str = "sim"  # sim | unitree
    transport: str = "direct"  # the sim target: driven in the robot node's memory, or over DDS (dds)
    dds_domain: int = 0
    dds_interface: str | None = None  # unitree: the NIC on the robot's network (sim over DDS: loopback)
    control_key: bytes = field(default_factory=control.new_key, repr=False)  # signs release and push

    def __post_init__(self) -> None:
        """Every numeric option checked once here (and the limits and timing again in each node): a NaN
        would pass every comparison of the safety filter."""
        check_option("max_target_step", self.max_step)
        check_option("limit_margin", self.limit_margin, inclusive=True)
        check_option("ramp_s", self.ramp_s, inclusive=True, flag="--ramp-s")
        check_option("ramp_rate", self.ramp_rate, flag="DeployConfig.ramp_rate")
        check_option("goal_hold", self.goal_hold_s)
        if self.fps is not None:
            check_option("fps", self.fps, high=10_000.0)
        if not 0 <= self.dds_domain <= 232:
            raise UfoError(f"--dds-domain {self.dds_domain}: DDS domain ids are 0 to 232")
        if len(self.control_key) < 16:
            raise UfoError("the control key must have at least 16 bytes")


def _robot_backend(cfg: DeployConfig, contract: Contract,
                   motor_order: tuple[str, ...]) -> tuple[Callable[[], Backend], Node | None]:
    """The robot node's backend factory (picklable), and the DDS sim robot node when the sim speaks DDS."""
    contract_path = cfg.export / CONTRACT_FILE
    sim = functools.partial(SimRobot.open, cfg.model, contract_path, cfg.record)
    if cfg.target not in TARGETS or cfg.transport not in TRANSPORTS:
        raise UfoError(f"--target {cfg.target} --transport {cfg.transport}: use a target of {TARGETS} and a "
                       f"transport of {TRANSPORTS}")
    if cfg.target == "sim" and cfg.transport == "direct":
        return sim, None
    if cfg.timing.lockstep:
        raise UfoError("--lockstep needs --target sim without --transport dds: a robot behind DDS keeps its own time")
    if cfg.target == "unitree" and cfg.transport != "direct":
        raise UfoError("--transport dds is for --target sim (a simulated robot behind Unitree's DDS interface); "
                       "--target unitree always speaks DDS")
    from ufo_core.deploy.dds import LOOPBACK
    from ufo_core.deploy.unitree import UnitreeBackend, UnitreeSettings, motor_indices

    motor_indices(contract, motor_order)  # refuse an unmapped robot here, before any node starts
    interface = cfg.dds_interface if cfg.target == "unitree" else cfg.dds_interface or LOOPBACK
    settings = UnitreeSettings(domain_id=cfg.dds_domain, interface=interface, timeout_s=cfg.timing.timeout_s,
                               motor_order=motor_order)
    backend = functools.partial(UnitreeBackend.open, str(contract_path), settings)
    if cfg.target == "unitree":
        return backend, None
    from ufo_core.deploy.dds_sim import DdsSimRobot

    return backend, DdsSimRobot(cfg.graph, cfg.timing, sim, domain_id=cfg.dds_domain, interface=interface)


def build_nodes(cfg: DeployConfig) -> list[Node]:
    """Robot, policy, encoder and source nodes for `cfg`, then the DDS sim robot when the sim speaks DDS."""
    contract = Contract.read(cfg.export / CONTRACT_FILE)
    model = DeployModel(cfg.model, contract)
    limits = SafetyLimits.for_contract(contract, model.joint_limits, max_step=cfg.max_step, margin=cfg.limit_margin,
                                       clamp=cfg.clamp)
    verify = functools.partial(DeployModel, cfg.model, contract)  # each node checks the export against the robot
    kind, _, arg = cfg.source.partition(":")
    hz = contract.control.control_hz
    if kind == "teleop":
        source = SourceNode(cfg.graph, cfg.timing, teleop=arg, n_joints=len(contract.robot.joint_names))
    elif kind == "file":
        clip = read_frames(arg, contract, fps=cfg.fps, standing_height=model.standing_height)
        source = SourceNode(cfg.graph, cfg.timing, frames=motion_frames(*clip, hz), loop=cfg.loop)
    elif kind == "goal":
        frames = goal_frames(*read_poses(arg, contract), hz, cfg.goal_hold_s)
        source = SourceNode(cfg.graph, cfg.timing, frames=frames, loop=cfg.loop)
    else:
        raise SourceError(f"--source {cfg.source!r}: use file:MOTION, goal:POSES or teleop:ADDRESS")
    backend, dds_sim = _robot_backend(cfg, contract, model.motor_order)
    nodes = [
        RobotNode(cfg.graph, cfg.timing, backend, limits, key=cfg.control_key, verify=verify, ramp_s=cfg.ramp_s,
                  ramp_rate=cfg.ramp_rate),
        PolicyNode(cfg.graph, cfg.timing, contract, functools.partial(load_policy, cfg.export), limits,
                   verify=verify),
        EncoderNode(cfg.graph, cfg.timing, contract, verify, functools.partial(load_encoder, cfg.export)),
        source,
    ]
    return [*nodes, dds_sim] if dds_sim is not None else nodes


class Runtime:
    """Runs nodes until `stop`; `processes` puts each in its own (spawned) process."""

    def __init__(self, nodes: list[Node], *, processes: bool, start_timeout_s: float = START_TIMEOUT_S):
        self.nodes, self.processes, self.start_timeout_s = nodes, processes, start_timeout_s
        ctx = multiprocessing.get_context("spawn")  # its events and shared text also work between threads
        self.go = ctx.Event()
        self.heartbeat = ctx.Value("d", time.monotonic())
        self._beating = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, name="ufo-heartbeat", daemon=True)
        self.startups = [Startup(ctx, self.go, self.heartbeat, os.getpid()) for _ in nodes]
        if processes:
            self.stop_event: Any = ctx.Event()
            self.workers: list[Any] = [ctx.Process(target=n.run, args=(self.stop_event, s), name=f"ufo-{n.name}",
                                                   daemon=True) for n, s in zip(nodes, self.startups, strict=True)]
        else:
            self.stop_event = threading.Event()
            self.workers = [threading.Thread(target=n.run, args=(self.stop_event, s), name=f"ufo-{n.name}",
                                             daemon=True) for n, s in zip(nodes, self.startups, strict=True)]

    def start(self, cancel: Callable[[], str | None] = lambda: None) -> None:
        """Start every node, wait until all are up (set up, every output link subscribed), then let them stream
        together. A node that fails, ends or is not up within the start timeout stops the graph with a
        `StartupError` naming it and what it was doing; so does `cancel` returning a reason (a signal)."""
        self.heartbeat.value = time.monotonic()
        self._beat.start()
        for w in self.workers:
            w.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not all(s.ready.is_set() for s in self.startups):
            ended = [(n, w, s) for n, w, s in zip(self.nodes, self.workers, self.startups, strict=True)
                     if not w.is_alive() and not s.ready.is_set()]
            late = time.monotonic() > deadline
            cancelled = cancel()
            if ended or late or cancelled:
                if cancelled:
                    problems = [f"start-up cancelled by {cancelled}"]
                elif ended:
                    problems = [f"node '{n.name}' ended{self._exit(w)}: {s.said()}" for n, w, s in ended]
                else:
                    problems = [f"node '{n.name}' is not up after {self.start_timeout_s:g} s: {s.said()}"
                                for n, s in zip(self.nodes, self.startups, strict=True) if not s.ready.is_set()]
                self.stop()
                raise StartupError("the deploy graph did not come up; " + "; ".join(problems))
            time.sleep(0.01)
        self.go.set()

    def _heartbeat(self) -> None:
        """The nodes' second line against an orphaned graph: they end when this stops (`node.Startup`)."""
        while not self._beating.wait(HEARTBEAT_EVERY_S):
            self.heartbeat.value = time.monotonic()

    def ended(self) -> list[str]:
        """'node: why' for each node that has ended (its last phase text says why)."""
        return [f"{n.name}{self._exit(w)}: {s.said()}" for n, w, s in zip(self.nodes, self.workers, self.startups,
                                                                          strict=True) if not w.is_alive()]

    def _exit(self, worker: Any) -> str:
        return f" (exit code {worker.exitcode})" if self.processes else ""

    def dead(self) -> list[str]:
        return [w.name for w in self.workers if not w.is_alive()]

    def stop(self, timeout_s: float = 3.0) -> None:
        """Stop every node (each runs its teardown: the robot node damps), killing one that does not end."""
        self.stop_event.set()
        deadline = time.monotonic() + timeout_s
        for w in self.workers:
            w.join(max(0.0, deadline - time.monotonic()))
            if self.processes and w.is_alive():
                w.kill()
                w.join(1.0)
        self._beating.set()

    def __enter__(self) -> Runtime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


STATUS_NODES = ("source", "encoder", "policy", "robot", "dds-sim")


def _finite_numbers(value: Any, depth: int = 0) -> bool:
    """Whether a status value is JSON of finite numbers, short strings, booleans and None, not nested deeply."""
    if isinstance(value, bool) or value is None:
        return True
    if isinstance(value, int | float):
        return math.isfinite(value)
    if isinstance(value, str):
        return len(value) <= 200
    if depth > 3:
        return False
    if isinstance(value, list):
        return len(value) <= 64 and all(_finite_numbers(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return len(value) <= 64 and all(isinstance(k, str) and _finite_numbers(v, depth + 1) for k, v in value.items())
    return False


def status_refusal(text: Any) -> str | None:
    """Why a status message must not reach the status line (None if it may): an unknown node, faults that are
    not counts, a missing or malformed field, values that are not finite."""
    if not isinstance(text, dict) or text.get("node") not in STATUS_NODES:
        return f"from an unknown node {text.get('node') if isinstance(text, dict) else text!r}"
    faults, proc = text.get("faults"), text.get("proc_ms")
    if not (isinstance(faults, dict) and all(isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool)
                                             and v >= 0 for k, v in faults.items())):
        return f"node {text['node']}: 'faults' is not a map of fault names to counts"
    if not (isinstance(proc, dict) and all(isinstance(proc.get(q), int | float) for q in ("p50", "p99"))):
        return f"node {text['node']}: 'proc_ms' lacks p50/p99"
    if not _finite_numbers(text):
        return f"node {text['node']}: a value that is not finite, too long or nested too deeply"
    return None


class Supervisor:
    """Collects the nodes' status messages and sends control messages (e-stop, release, push)."""

    def __init__(self, graph: Graph, key: bytes):
        from ufo_core.deploy.faults import FaultLog

        self.key = key
        self.faults = FaultLog("supervisor")
        self.statuses: dict[str, dict[str, Any]] = {}
        self.inbox = Subscriber("supervisor ← status", graph.status, MsgType.STATUS, self.faults,
                                timeout_s=2.0, bind=True)
        self.control = Publisher(graph.control, bind=False)

    def poll(self, timeout_s: float = 0.0) -> dict[str, dict[str, Any]]:
        for msg in self.inbox.poll(timeout_s):
            why = status_refusal(msg.text)
            if why is not None:
                self.faults.add("supervisor: invalid status", why)
                continue
            self.statuses[msg.text["node"]] = msg.text | {"received": time.monotonic()}
        return self.statuses

    def send(self, op: str, **fields: Any) -> None:
        """A control message, signed under the run's key (release and push need it; e-stop does not)."""
        self.control.send(MsgType.CONTROL, text=control.sign(self.key, op, **fields))

    def close(self) -> None:
        self.inbox.close()
        self.control.close()
