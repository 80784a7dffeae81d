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
import multiprocessing
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ufo_core.deploy.contract import CONTRACT_FILE, Contract
from ufo_core.deploy.encoder_node import EncoderNode, load_encoder
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.motion_file import read_frames, read_poses
from ufo_core.deploy.node import Graph, Node, Startup, Timing
from ufo_core.deploy.policy_node import PolicyNode, load_policy
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.robot_node import RobotNode
from ufo_core.deploy.safety import SafetyLimits
from ufo_core.deploy.sim_robot import Backend, SimRobot
from ufo_core.deploy.source import SourceError, SourceNode, goal_frames, motion_frames
from ufo_core.deploy.wire import MsgType
from ufo_core.errors import UfoError

#: Default rate limit: the largest change of one joint's target between two commands (rad; 25 rad/s at 50 Hz).
MAX_TARGET_STEP = 0.5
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
    limit_margin: float | None = None
    fps: float | None = None  # of a motion file that states no rate of its own (--fps)
    goal_hold_s: float = 3.0
    loop: bool = False
    record: bool = False  # the sim robot keeps what it receives (tests)
    target: str = "sim"  # sim | unitree
    transport: str = "direct"  # the sim target: driven in the robot node's memory, or over DDS (dds)
    dds_domain: int = 0
    dds_interface: str | None = None  # unitree: the NIC on the robot's network (sim over DDS: loopback)


def _robot_backend(cfg: DeployConfig, contract: Contract) -> tuple[Callable[[], Backend], Node | None]:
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

    motor_indices(contract)  # refuse an unmapped robot here, before any node starts
    interface = cfg.dds_interface if cfg.target == "unitree" else cfg.dds_interface or LOOPBACK
    settings = UnitreeSettings(domain_id=cfg.dds_domain, interface=interface, timeout_s=cfg.timing.timeout_s)
    backend = functools.partial(UnitreeBackend.open, str(contract_path), settings)
    if cfg.target == "unitree":
        return backend, None
    from ufo_core.deploy.dds_sim import DdsSimRobot

    return backend, DdsSimRobot(cfg.graph, cfg.timing, sim, domain_id=cfg.dds_domain, interface=interface)


def build_nodes(cfg: DeployConfig) -> list[Node]:
    """Robot, policy, encoder and source nodes for `cfg`, then the DDS sim robot when the sim speaks DDS."""
    contract = Contract.read(cfg.export / CONTRACT_FILE)
    model = DeployModel(cfg.model, contract)
    limits = SafetyLimits.for_contract(contract, model.joint_limits, max_step=cfg.max_step, margin=cfg.limit_margin)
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
    backend, dds_sim = _robot_backend(cfg, contract)
    nodes = [
        RobotNode(cfg.graph, cfg.timing, backend, limits),
        PolicyNode(cfg.graph, cfg.timing, contract, functools.partial(load_policy, cfg.export), limits),
        EncoderNode(cfg.graph, cfg.timing, contract, functools.partial(DeployModel, cfg.model, contract),
                    functools.partial(load_encoder, cfg.export)),
        source,
    ]
    return [*nodes, dds_sim] if dds_sim is not None else nodes


class Runtime:
    """Runs nodes until `stop`; `processes` puts each in its own (spawned) process."""

    def __init__(self, nodes: list[Node], *, processes: bool, start_timeout_s: float = START_TIMEOUT_S):
        self.nodes, self.processes, self.start_timeout_s = nodes, processes, start_timeout_s
        ctx = multiprocessing.get_context("spawn")  # its events and shared text also work between threads
        self.go = ctx.Event()
        self.startups = [Startup(ctx, self.go) for _ in nodes]
        if processes:
            self.stop_event: Any = ctx.Event()
            self.workers: list[Any] = [ctx.Process(target=n.run, args=(self.stop_event, s), name=f"ufo-{n.name}",
                                                   daemon=True) for n, s in zip(nodes, self.startups, strict=True)]
        else:
            self.stop_event = threading.Event()
            self.workers = [threading.Thread(target=n.run, args=(self.stop_event, s), name=f"ufo-{n.name}",
                                             daemon=True) for n, s in zip(nodes, self.startups, strict=True)]

    def start(self) -> None:
        """Start every node, wait until all are up (set up, every output link subscribed), then let them stream
        together. A node that fails, ends or is not up within the start timeout stops the graph with a
        `StartupError` naming it and what it was doing."""
        for w in self.workers:
            w.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not all(s.ready.is_set() for s in self.startups):
            ended = [(n, w, s) for n, w, s in zip(self.nodes, self.workers, self.startups, strict=True)
                     if not w.is_alive() and not s.ready.is_set()]
            late = time.monotonic() > deadline
            if ended or late:
                if ended:
                    problems = [f"node '{n.name}' ended{self._exit(w)}: {s.said()}" for n, w, s in ended]
                else:
                    problems = [f"node '{n.name}' is not up after {self.start_timeout_s:g} s: {s.said()}"
                                for n, s in zip(self.nodes, self.startups, strict=True) if not s.ready.is_set()]
                self.stop()
                raise StartupError("the deploy graph did not come up; " + "; ".join(problems))
            time.sleep(0.01)
        self.go.set()

    def _exit(self, worker: Any) -> str:
        return f" (exit code {worker.exitcode})" if self.processes else ""

    def dead(self) -> list[str]:
        return [w.name for w in self.workers if not w.is_alive()]

    def stop(self, timeout_s: float = 3.0) -> None:
        self.stop_event.set()
        deadline = time.monotonic() + timeout_s
        for w in self.workers:
            w.join(max(0.0, deadline - time.monotonic()))
            if self.processes and w.is_alive():
                w.kill()
                w.join(1.0)

    def __enter__(self) -> Runtime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Supervisor:
    """Collects the nodes' status messages and sends control messages (e-stop, release, push)."""

    def __init__(self, graph: Graph):
        from ufo_core.deploy.faults import FaultLog

        self.faults = FaultLog("supervisor")
        self.statuses: dict[str, dict[str, Any]] = {}
        self.inbox = Subscriber("supervisor ← status", graph.status, MsgType.STATUS, self.faults,
                                timeout_s=2.0, bind=True)
        self.control = Publisher(graph.control, bind=False)

    def poll(self, timeout_s: float = 0.0) -> dict[str, dict[str, Any]]:
        for msg in self.inbox.poll(timeout_s):
            if msg.text and "node" in msg.text:
                self.statuses[str(msg.text["node"])] = msg.text | {"received": time.monotonic()}
        return self.statuses

    def send(self, op: str, **fields: Any) -> None:
        self.control.send(MsgType.CONTROL, text={"op": op, **fields})

    def close(self) -> None:
        self.inbox.close()
        self.control.close()
