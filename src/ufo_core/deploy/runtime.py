"""Assembling and running the node graph of `ufo deploy`:

    source ──FRAME──▶ encoder ──LATENT──▶ policy ──COMMAND──▶ robot (safety filter ▶ backend)
                                            ▲                   │
                                            └──────STATE────────┘
    keyboard / tools ──CONTROL (e-stop, release, push)──▶ robot
    every node ──STATUS──▶ supervisor (status line)

Each node runs in its own process (`processes=True`, what `ufo deploy` does: a stalled or crashed node
cannot stall the others) or in a thread of this one (tests).
"""

from __future__ import annotations

import functools
import multiprocessing
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ufo_core.deploy.contract import CONTRACT_FILE, Contract
from ufo_core.deploy.encoder_node import EncoderNode, load_encoder
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.policy_node import PolicyNode, load_policy
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.robot_node import RobotNode
from ufo_core.deploy.safety import SafetyLimits
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.deploy.source import SourceError, SourceNode, goal_frames, motion_frames, read_frames
from ufo_core.deploy.wire import MsgType

#: Default rate limit: the largest change of one joint's target between two commands (rad; 25 rad/s at 50 Hz).
MAX_TARGET_STEP = 0.5


@dataclass(frozen=True)
class DeployConfig:
    export: Path
    model: Path  # the deploy model bundle (`ufo_core.deploy.prepare`)
    source: str  # file:MOTION | goal:POSES | teleop:ADDRESS
    graph: Graph = field(default_factory=Graph.tcp)
    timing: Timing = field(default_factory=Timing)
    max_step: float = MAX_TARGET_STEP
    limit_margin: float | None = None
    fps: float | None = None  # of a CSV motion file
    goal_hold_s: float = 3.0
    loop: bool = False
    record: bool = False  # the sim robot keeps what it receives (tests)


def build_nodes(cfg: DeployConfig) -> list[Node]:
    """Source, encoder, policy and sim robot nodes for `cfg` (source and robot last in, first out)."""
    contract = Contract.read(cfg.export / CONTRACT_FILE)
    model = DeployModel(cfg.model, contract)
    limits = SafetyLimits.for_contract(contract, model.joint_limits, max_step=cfg.max_step, margin=cfg.limit_margin)
    kind, _, arg = cfg.source.partition(":")
    hz = contract.control.control_hz
    if kind == "teleop":
        source = SourceNode(cfg.graph, cfg.timing, teleop=arg, n_joints=len(contract.robot.joint_names))
    elif kind in ("file", "goal"):
        root_pos, root_quat, joint_pos, fps = read_frames(arg, contract, fps=cfg.fps)
        frames = (motion_frames(root_pos, root_quat, joint_pos, fps, hz) if kind == "file"
                  else goal_frames(root_pos, root_quat, joint_pos, hz, cfg.goal_hold_s))
        source = SourceNode(cfg.graph, cfg.timing, frames=frames, loop=cfg.loop)
    else:
        raise SourceError(f"--source {cfg.source!r}: use file:MOTION, goal:POSES or teleop:ADDRESS")
    return [
        RobotNode(cfg.graph, cfg.timing, functools.partial(SimRobot.open, cfg.model, cfg.export / CONTRACT_FILE,
                                                           cfg.record), limits),
        PolicyNode(cfg.graph, cfg.timing, contract, functools.partial(load_policy, cfg.export), limits),
        EncoderNode(cfg.graph, cfg.timing, contract, functools.partial(DeployModel, cfg.model, contract),
                    functools.partial(load_encoder, cfg.export)),
        source,
    ]


class Runtime:
    """Runs nodes until `stop`; `processes` puts each in its own (spawned) process."""

    def __init__(self, nodes: list[Node], *, processes: bool):
        self.nodes, self.processes = nodes, processes
        if processes:
            ctx = multiprocessing.get_context("spawn")
            self.stop_event: Any = ctx.Event()
            self.workers: list[Any] = [ctx.Process(target=n.run, args=(self.stop_event,), name=f"ufo-{n.name}",
                                                   daemon=True) for n in nodes]
        else:
            self.stop_event = threading.Event()
            self.workers = [threading.Thread(target=n.run, args=(self.stop_event,), name=f"ufo-{n.name}",
                                             daemon=True) for n in nodes]

    def start(self) -> None:
        for w in self.workers:
            w.start()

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
