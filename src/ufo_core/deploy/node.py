"""What every deploy node shares: the graph's addresses, a run loop that stops on an event, the start-up
handshake, and a status message (rates, latencies, faults) published twice a second for `ufo deploy`'s status
line.

**No node without a live parent.** A node process asks Linux to send it SIGTERM when the process that
started it dies (`prctl(PR_SET_PDEATHSIG)`, set first thing in the child, then the parent is checked once in
case it died before that), and, as a second line, watches a heartbeat the runtime's main process writes to
shared memory every `HEARTBEAT_EVERY_S`: a heartbeat older than `HEARTBEAT_TIMEOUT_S` (the main process is
gone or wedged) ends the node like a stop. SIGTERM stops the node's loop and SIGINT is ignored (Ctrl-C
reaches the whole process group; the main process turns it into an e-stop, then stops the nodes). Ending,
whatever the reason, runs the node's teardown: the robot node damps the robot there.

A node is configured in its constructor (plain, picklable values) and opens its sockets in `run`, so the same
object runs in a thread (tests) or in its own process (`ufo deploy`, `multiprocessing` spawn).

**Start-up.** Nodes start at once but come up at different speeds (loading ONNX Runtime and MuJoCo in a fresh
process takes seconds), and a ZeroMQ message sent before its subscriber joined is lost, or queued until it is
stale. So a node sets itself up, then waits until every one of its output links has a subscriber (the XPUB
handshake, `Publisher.has_subscriber`), says it is ready, and streams only once the runtime has seen every
node ready (`Startup.go`). What it is doing meanwhile is in `Startup.phase`, for the runtime's error message.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ufo_core.deploy.faults import FaultLog
from ufo_core.deploy.link import Publisher
from ufo_core.deploy.safety import check_option
from ufo_core.deploy.wire import MsgType
from ufo_core.errors import UfoError

STATUS_EVERY_S = 0.5
#: Room for a node's phase text in shared memory: a set-up error carries paths, a library's own message and the
#: fix at its end, which a short buffer would cut off.
PHASE_BYTES = 4096
#: The main process's heartbeat: written this often, and a node whose heartbeat is older than the timeout ends.
HEARTBEAT_EVERY_S = 0.05
HEARTBEAT_TIMEOUT_S = 1.0
_PR_SET_PDEATHSIG, _PR_SET_NAME = 1, 15


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class Graph:
    """ZeroMQ endpoints of the node graph. Each data link is bound by its publisher; `control` is bound by
    the robot (any number of senders connect: keyboard, tools, tests; on `control_bind` instead where the
    e-stop port must be reachable from another machine) and `status` by the supervisor."""

    frames: str
    latent: str
    state: str
    command: str
    control: str
    status: str
    control_bind: str | None = None

    @classmethod
    def tcp(cls, host: str = "127.0.0.1", base_port: int = 5760, control_host: str | None = None) -> Graph:
        names = ("frames", "latent", "state", "command", "control", "status")
        ports = {n: base_port + i for i, n in enumerate(names)}
        bind = f"tcp://{control_host}:{ports['control']}" if control_host else None
        return cls(**{n: f"tcp://{host}:{p}" for n, p in ports.items()}, control_bind=bind)


@dataclass(frozen=True)
class Timing:
    """Watchdog and staleness settings shared by the nodes (seconds)."""

    timeout_s: float = 0.1  # a link without a valid message for this long is dead
    max_age_s: float = 0.05  # a message older than this on arrival is stale
    lockstep: bool = False  # the robot waits for each step's command (deterministic; not real time)
    lockstep_timeout_s: float = 5.0  # how long a lockstep robot waits before it damps
    robot_lost_s: float = 1.0  # a robot state silent this long: e-stop and end the run (non-zero exit)

    def __post_init__(self) -> None:
        for name, flag in (("timeout_s", "--timeout-ms"), ("max_age_s", "--timeout-ms"),
                           ("lockstep_timeout_s", None), ("robot_lost_s", "--robot-lost-s")):
            check_option(name, getattr(self, name), flag=flag or f"Timing.{name}")


class Startup:
    """The handshake between the runtime and one node: `ready` (set by the node), `go` (set by the runtime
    for every node at once) and `phase` (a short text the node updates), shared across processes."""

    def __init__(self, ctx: Any, go: Any, heartbeat: Any, parent_pid: int):
        self.ready, self.go, self.heartbeat, self.parent_pid = ctx.Event(), go, heartbeat, parent_pid
        self.phase = ctx.Array("c", PHASE_BYTES)

    def orphaned(self) -> str | None:
        """Why this node must end although nobody stopped it: its parent died, or its heartbeat is stale."""
        if multiprocessing.parent_process() is not None and os.getppid() != self.parent_pid:
            return f"the main process (pid {self.parent_pid}) is gone"
        age = time.monotonic() - self.heartbeat.value
        if age > HEARTBEAT_TIMEOUT_S:
            return f"no heartbeat from the main process for {age:.1f} s"
        return None

    def say(self, text: str) -> None:
        self.phase.value = text.encode()[: len(self.phase) - 1]

    def said(self) -> str:
        return self.phase.value.decode(errors="replace")


class Node:
    name = "node"
    #: False for a node that stands for hardware, which runs from power-on whoever listens (the DDS sim robot:
    #: the robot node waits for its state before it is ready itself).
    waits_for_go = True

    def __init__(self, graph: Graph, timing: Timing):
        self.graph, self.timing = graph, timing
        self.faults = FaultLog(self.name)
        self.proc_s: list[float] = []  # processing time per handled input (receive → send)
        self._status: Publisher | None = None
        self._next_status = 0.0
        self.ready = threading.Event()  # set once the sockets are open (for in-thread use)

    def __getstate__(self) -> dict[str, Any]:
        """For a node process: the configuration only (the fault log and events are made anew there)."""
        return {k: v for k, v in self.__dict__.items() if k not in ("faults", "ready")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.faults, self.ready = FaultLog(self.name), threading.Event()

    def _guard_process(self, startup: Startup) -> None:
        """In a node process: die with the parent (SIGTERM), stop on SIGTERM, leave SIGINT to the parent."""
        self._terminated = False
        if multiprocessing.parent_process() is None:
            return  # a thread of the main process: its signals are the main process's

        def terminate(signum: int, frame: Any) -> None:
            self._terminated = True

        signal.signal(signal.SIGTERM, terminate)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if sys.platform.startswith("linux"):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
            libc.prctl(_PR_SET_NAME, ctypes.c_char_p(f"ufo-{self.name}".encode()[:15]), 0, 0, 0)  # for ps, top
        if os.getppid() != startup.parent_pid:  # the parent died before the death signal was set
            self._terminated = True

    def _should_end(self, stop: StopEvent, startup: Startup) -> bool:
        if stop.is_set():
            return True
        why = "SIGTERM" if self._terminated else startup.orphaned()
        if why is not None:
            self.faults.add(f"{self.name}: orphaned", f"{why}: stopping (the robot node damps)")
            startup.say(f"ended: {why}")
            return True
        return False

    def run(self, stop: StopEvent, startup: Startup) -> None:
        self._guard_process(startup)
        self._status = Publisher(self.graph.status, bind=False)
        set_up = False
        try:
            startup.say("setting up")
            try:
                self.setup()
            except UfoError as exc:
                # Bad input (a truncated ONNX file, a robot that does not answer): the message says what to fix
                # and the runtime's error names this node with it. Re-raising would print the traceback of the
                # node's process before that error; SystemExit ends a process with exit code 1 and a thread
                # silently, both without one.
                startup.say(f"failed to set up: {type(exc).__name__}: {exc}")
                raise SystemExit(1) from None
            except BaseException as exc:  # a bug: its traceback is what the report needs
                startup.say(f"failed to set up: {type(exc).__name__}: {exc}")
                raise
            set_up = True
            for link, publisher, peer in self.outputs():
                while not publisher.has_subscriber():
                    startup.say(f"waiting for the {peer} node to subscribe to its {link} link ({publisher.address})")
                    if self._should_end(stop, startup):
                        return
                    time.sleep(0.005)
            startup.say("ready")
            self.ready.set()
            startup.ready.set()
            while self.waits_for_go and not startup.go.wait(0.05):
                if self._should_end(stop, startup):
                    return
            self.begin()
            while not self._should_end(stop, startup):
                self.step()
                self._maybe_status()
        except UfoError as exc:  # a fault the node ends on (a lost robot): named for the runtime, no traceback
            startup.say(f"ended: {type(exc).__name__}: {exc}")
            raise SystemExit(1) from None
        finally:
            if set_up:
                self.teardown()
            self._status.close()

    def setup(self) -> None:
        raise NotImplementedError

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        """The data links this node publishes, as (link, publisher, the node expected to subscribe): start-up
        waits until each has a subscriber."""
        return []

    def begin(self) -> None:
        """Called once every node is ready, just before the first step: where a node's clock starts."""

    def step(self) -> None:
        """One pass of the node's loop; it must return within a few milliseconds so that stop is seen."""
        raise NotImplementedError

    def teardown(self) -> None:
        raise NotImplementedError

    def status(self) -> dict[str, Any]:
        """This node's part of the status message (rates, latencies, mode)."""
        return {}

    def record_processing(self, seconds: float) -> None:
        self.proc_s.append(seconds)
        if len(self.proc_s) > 400:
            del self.proc_s[:200]

    def _maybe_status(self) -> None:
        now = time.monotonic()
        if now < self._next_status:
            return
        self._next_status = now + STATUS_EVERY_S
        proc = np.asarray(self.proc_s[-200:]) * 1000.0
        text = {"node": self.name, "faults": self.faults.summary(), **self.status(),
                "proc_ms": {"p50": float(np.percentile(proc, 50)) if proc.size else 0.0,
                            "p99": float(np.percentile(proc, 99)) if proc.size else 0.0}}
        self._status.send(MsgType.STATUS, text=text)
