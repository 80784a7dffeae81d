"""Deploy runtime safety under injected faults, with real processes and real sockets on loopback.

- `ufo deploy` itself (a subprocess, the sim robot behind DDS, an independent rt/lowcmd reader here): kill -9
  of the main process leads to damping commands within the command timeout, then every node is gone; SIGINT
  and SIGTERM at every phase (start-up, HOLD, RUN, a fault) e-stop and end every node with 128 + the signal;
  a silent robot state e-stops and exits 1; `--duration` counts from RUN; NaN options are refused.
- The graph in node processes over DDS: a 1 s state outage damps within the timeout, is a named fault, and
  PD resumes from the measured pose through a rate-limited ramp, never at the old target.
- The robot node alone (its sockets driven from here): HOLD ramps to the default pose to its end, then onto
  the policy's first target without a jump; targets are clamped to the joint range; NaN-stamped,
  future-stamped and oversized messages are dropped without harm; release and push need the run's key;
  a stale heartbeat ends the nodes (and damps).
- Hostile status messages neither crash the supervisor nor inject rich markup; a contract whose gains,
  clip or rates disagree with the robot is refused by every node; a taken port is one line naming it.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zmq

from tests.test_deploy_runtime import deploy_setup, free_graph, wait_for
from ufo_core.deploy import control
from ufo_core.deploy.contract import CONTRACT_FILE, Contract, ContractError
from ufo_core.deploy.link import PortInUse, Publisher, Subscriber
from ufo_core.deploy.node import Graph, Timing
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.runtime import DeployConfig, Runtime, StartupError, Supervisor, build_nodes
from ufo_core.deploy.safety import Mode, OptionError, SafetyLimits
from ufo_core.deploy.wire import MAX_MESSAGE_BYTES, MsgType, encode

TIMING = Timing(timeout_s=0.2, max_age_s=0.1)  # generous for a loaded 2-core machine, as in the runtime tests
SLACK_S = 0.5
RAMP_S = 0.3
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> SimpleNamespace:
    return deploy_setup(tmp_path_factory)


# ---------------------------------------------------------------------------------------------- helpers


def free_base_port() -> int:
    """A base port with six consecutive free ports after it."""
    for _ in range(100):
        base = random.randint(20000, 60000)
        sockets = []
        try:
            for i in range(6):
                s = socket.socket()
                sockets.append(s)
                s.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for s in sockets:
                s.close()
    raise RuntimeError("no six consecutive free ports")


def children(pid: int) -> dict[int, str]:
    """pid → process name (`ufo-robot`, ... as the nodes name themselves) of `pid`'s child processes."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                comm = (entry / "comm").read_text().strip()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                found[int(entry.name)] = comm
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


class LowCmdSpy:
    """What the robot receives, read here on its own DDS participant: every rt/lowcmd (arrival, q and Kp of
    the contract's joints) and every rt/lowstate (arrival, measured q)."""

    def __init__(self, domain: int, contract: Contract, motor_order: tuple[str, ...]):
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from ufo_core.deploy.dds import COMMAND_READER_QOS, LOOPBACK, participant
        from ufo_core.deploy.unitree import motor_indices
        from ufo_core.deploy.unitree_hg import LOWCMD_TOPIC, LOWSTATE_TOPIC, LowCmd_, LowState_

        self.kinds = (LowCmd_, LowState_)
        self.motors = motor_indices(contract, motor_order).tolist()
        self.dp = participant(domain, LOOPBACK)
        self.topics = [Topic(self.dp, LOWCMD_TOPIC, LowCmd_), Topic(self.dp, LOWSTATE_TOPIC, LowState_)]
        self.cmd_reader = DataReader(self.dp, self.topics[0], COMMAND_READER_QOS)
        self.state_reader = DataReader(self.dp, self.topics[1])
        self.commands: list[tuple[float, np.ndarray, float]] = []
        self.states: list[tuple[float, np.ndarray]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        cmd_type, state_type = self.kinds
        while not self.stop.is_set():
            now = time.monotonic()
            for m in self.cmd_reader.take(64):
                if isinstance(m, cmd_type):
                    self.commands.append((now, np.array([m.motor_cmd[i].q for i in self.motors]),
                                          max(m.motor_cmd[i].kp for i in self.motors)))
            for s in self.state_reader.take(64):
                if isinstance(s, state_type):
                    self.states.append((now, np.array([s.motor_state[i].q for i in self.motors])))
            time.sleep(0.001)

    def pd_since(self, t: float) -> list[tuple[float, np.ndarray, float]]:
        return [c for c in list(self.commands) if c[0] > t and c[2] > 0]

    def first_damping_after(self, t: float) -> float | None:
        return next((c[0] for c in list(self.commands) if c[0] > t and c[2] == 0), None)

    def close(self) -> None:
        from ufo_core.deploy.dds import close

        self.stop.set()
        self.thread.join(2)
        close(self.cmd_reader, self.state_reader, *self.topics, self.dp)


class Deploy:
    """`ufo deploy --target sim --transport dds` in its own session (a signal to its group is a Ctrl-C), with
    a spy on its DDS domain."""

    def __init__(self, setup: SimpleNamespace, *args: str, ramp_s: float = RAMP_S):
        pytest.importorskip("cyclonedds")
        self.domain = random.randint(100, 200)
        self.spy = LowCmdSpy(self.domain, setup.contract, DeployModel(setup.model, setup.contract).motor_order)
        cmd = [sys.executable, "-m", "ufo_core", "deploy", "--export", str(setup.export), "--robot-model",
               str(setup.model), "--source", f"file:{setup.motion}", "--loop", "--target", "sim", "--transport",
               "dds", "--dds-domain", str(self.domain), "--base-port", str(free_base_port()), "--timeout-ms",
               str(1000 * TIMING.timeout_s), "--ramp-s", str(ramp_s), *args]
        self.started = time.monotonic()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, cwd=ROOT)
        self.nodes: dict[int, str] = {}

    def wait_for_pd(self, seconds: float, timeout_s: float = 90.0) -> None:
        """Until PD commands have flowed for `seconds` (HOLD's ramp, then RAMP and RUN)."""
        first = None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self.proc.poll() is None:
            pd = self.spy.pd_since(self.started)
            first = pd[0][0] if pd else None
            if first is not None and time.monotonic() - first > seconds:
                self.nodes = children(self.proc.pid)
                return
            time.sleep(0.05)
        raise AssertionError(f"no PD commands for {seconds} s: {self.finish()}")

    def node(self, name: str) -> int:
        (pid,) = [p for p, comm in self.nodes.items() if comm == f"ufo-{name}"]
        return pid

    def finish(self, timeout_s: float = 30.0) -> str:
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            out, _ = self.proc.communicate()
        self.spy.close()
        return out

    def nodes_gone(self, timeout_s: float = 5.0) -> bool:
        return wait_for(lambda: not any(alive(p) for p in self.nodes), timeout_s) is not None


# ---------------------------------------------------------------------------------------------- ufo deploy


def test_kill_9_of_the_main_process_damps_within_the_timeout_and_ends_every_node(setup):
    run = Deploy(setup)
    try:
        run.wait_for_pd(1.5)
        assert {"ufo-robot", "ufo-policy", "ufo-encoder", "ufo-source", "ufo-dds-sim"} <= set(run.nodes.values())
        killed = time.monotonic()
        os.kill(run.proc.pid, signal.SIGKILL)
        assert run.nodes_gone(), f"nodes left running: {[run.nodes[p] for p in run.nodes if alive(p)]}"
        damped = run.spy.first_damping_after(killed)
        assert damped is not None, f"no damping command after the main process died: {run.finish()}"
        print(f"\nkill -9 of ufo deploy: damping {1000 * (damped - killed):.0f} ms later, every node gone")
        assert damped - killed <= TIMING.timeout_s + SLACK_S
        assert not run.spy.pd_since(damped), "PD commands after the damping ones"
    finally:
        run.finish()


@pytest.mark.parametrize("phase, sig", [("start-up", signal.SIGTERM), ("HOLD", signal.SIGINT),
                                        ("RUN", signal.SIGINT), ("RUN twice", signal.SIGINT),
                                        ("fault", signal.SIGTERM)])
def test_sigint_and_sigterm_e_stop_at_every_phase(setup, phase, sig):
    """The signal goes to the whole process group for SIGINT (a Ctrl-C), to the main process for SIGTERM.
    After it: no PD command once damping began, exit code 128 + signal, every node gone."""
    run = Deploy(setup, ramp_s=30.0 if phase == "HOLD" else RAMP_S)
    try:
        if phase == "start-up":  # the node processes exist, the graph is not up yet
            assert wait_for(lambda: any(n.startswith("ufo-") for n in children(run.proc.pid).values()), 60)
            run.nodes = children(run.proc.pid)
        else:
            run.wait_for_pd(0.5 if phase == "HOLD" else 1.5)
        if phase == "fault":
            os.kill(run.node("dds-sim"), signal.SIGSTOP)  # the robot's state stops: DAMP, "state lost"
            time.sleep(0.5)
        sent = time.monotonic()
        (os.killpg if sig == signal.SIGINT else os.kill)(run.proc.pid, sig)
        if phase == "RUN twice":
            time.sleep(0.05)
            os.killpg(run.proc.pid, sig)
        out = run.finish()  # (a stopped sim robot is killed by the runtime's stop)
        print(f"\n{phase}: {sig.name} → exit {run.proc.returncode} after {time.monotonic() - sent:.1f} s")
        assert run.proc.returncode == 128 + sig, out
        assert run.nodes_gone(), f"{phase}: nodes left running"
        damped = run.spy.first_damping_after(sent)
        if phase != "start-up":
            assert damped is not None and damped - sent <= TIMING.timeout_s + SLACK_S, (phase, out)
            assert not run.spy.pd_since(damped), f"{phase}: PD commands after the e-stop"
    finally:
        if phase == "fault":
            for pid in run.nodes:
                if alive(pid):
                    os.kill(pid, signal.SIGCONT)
        run.finish()


def test_a_silent_robot_is_a_fault_then_an_e_stop_and_a_non_zero_exit(setup):
    run = Deploy(setup, "--robot-lost-s", "0.6")
    try:
        run.wait_for_pd(1.0)
        sim = run.node("dds-sim")
        stopped = time.monotonic()
        os.kill(sim, signal.SIGSTOP)
        out = run.finish(timeout_s=20.0)
        took = time.monotonic() - stopped
        print(f"\nrobot state silenced: exit {run.proc.returncode} {took:.1f} s later")
        assert run.proc.returncode == 1, out
        assert "robot: state lost" in out and "robot: lost" in out and "RobotLost" in out, out
        assert "--robot-lost-s" in out
        damped = run.spy.first_damping_after(stopped)
        assert damped is not None and damped - stopped <= TIMING.timeout_s + SLACK_S
        assert not run.spy.pd_since(damped)
    finally:
        for pid in run.nodes:
            if alive(pid):
                os.kill(pid, signal.SIGCONT)
        run.finish()


def test_duration_counts_from_run(setup):
    run = Deploy(setup, "--duration", "1.0", "--max-target-step", "100")  # the tiny test policy jumps
    out = run.finish(timeout_s=120.0)
    ended = time.monotonic()
    pd = run.spy.pd_since(run.started)
    assert run.proc.returncode == 0, out
    assert pd, out
    # PD starts with HOLD's ramp (RAMP_S), then RAMP onto the policy's target (≥ RAMP_S), then 1 s of RUN
    print(f"\n--duration 1: {ended - pd[0][0]:.1f} s from the first PD command to the exit, "
          f"{ended - run.started:.1f} s in all")
    assert ended - pd[0][0] >= 1.0 + 2 * RAMP_S


@pytest.mark.parametrize("option, value", [("--max-target-step", "nan"), ("--limit-margin", "nan"),
                                           ("--timeout-ms", "inf"), ("--max-target-step", "-1"),
                                           ("--ramp-s", "nan"), ("--robot-lost-s", "0")])
def test_non_finite_or_out_of_range_options_are_refused(setup, option, value):
    proc = subprocess.run([sys.executable, "-m", "ufo_core", "deploy", "--export", str(setup.export),
                           "--robot-model", str(setup.model), "--source", f"file:{setup.motion}", option, value],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert option in proc.stderr and "finite" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_nan_limits_and_timing_are_refused_by_every_constructor_and_node(setup):
    with pytest.raises(OptionError, match="--max-target-step"):
        DeployConfig(export=setup.export, model=setup.model, source="file:x", max_step=float("nan"))
    with pytest.raises(OptionError, match="--timeout-ms"):
        Timing(timeout_s=float("nan"))
    limits = SafetyLimits.for_contract(setup.contract, DeployModel(setup.model, setup.contract).joint_limits,
                                       max_step=0.5)
    with pytest.raises(OptionError, match="--limit-margin"):
        SafetyLimits.for_contract(setup.contract, np.zeros((29, 2)), max_step=0.5, margin=float("nan"))
    # limits as a node process receives them (pickled, no constructor): the node's own check refuses them
    tampered = object.__new__(SafetyLimits)
    object.__setattr__(tampered, "__dict__", {**limits.__dict__, "max_step": float("nan")})
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=free_graph(),
                       timing=TIMING)
    robot = build_nodes(cfg)[0]
    robot.limits = tampered
    with pytest.raises(StartupError, match=r"(?s)node 'robot' ended.*--max-target-step nan"):
        Runtime([robot], processes=False, start_timeout_s=20).start()


# ---------------------------------------------------------------------------------------------- state outage


@pytest.fixture(scope="module")
def dds_graph(setup):
    pytest.importorskip("cyclonedds")
    domain = random.randint(100, 200)
    graph = free_graph()
    timing = Timing(timeout_s=TIMING.timeout_s, max_age_s=TIMING.max_age_s, robot_lost_s=10.0)
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=timing, max_step=100.0, loop=True, target="sim", transport="dds", dds_domain=domain,
                       ramp_s=RAMP_S)
    nodes = build_nodes(cfg)
    spy = LowCmdSpy(domain, setup.contract, DeployModel(setup.model, setup.contract).motor_order)
    supervisor = Supervisor(graph, cfg.control_key)
    runtime = Runtime(nodes, processes=True)
    runtime.start()
    yield SimpleNamespace(runtime=runtime, supervisor=supervisor, spy=spy, cfg=cfg, nodes=nodes)
    runtime.stop()
    supervisor.close()
    spy.close()


def robot_status(g, predicate, timeout_s: float) -> dict | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        s = g.supervisor.poll(0.05).get("robot")
        if s is not None and predicate(s):
            return s
    return None


def test_a_state_outage_damps_then_ramps_from_the_measured_pose(dds_graph):
    g = dds_graph
    assert robot_status(g, lambda s: s["mode"] == "RUN", 60) is not None, g.supervisor.statuses
    time.sleep(0.5)
    (pid,) = [w.pid for w, n in zip(g.runtime.workers, g.nodes, strict=True) if n.name == "dds-sim"]
    paused = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    try:
        damped = wait_for(lambda: g.spy.first_damping_after(paused) is not None, 2.0)
        lost = robot_status(g, lambda s: s["mode"] == "DAMP" and s["faults"].get("robot: state lost"), 2.0)
        time.sleep(1.0)
    finally:
        os.kill(pid, signal.SIGCONT)
    resumed = time.monotonic()
    assert damped is not None and damped <= TIMING.timeout_s + SLACK_S, f"damping {damped} s after the outage"
    assert lost is not None, g.supervisor.statuses["robot"]
    assert robot_status(g, lambda s: s["mode"] == "RUN", 10) is not None, "did not run again"
    pd = g.spy.pd_since(resumed)
    assert pd, "no PD command after the state came back"
    # the first PD command after the outage starts at the measured pose, not at the policy's old target
    first_t, first_q, _ = pd[0]
    measured = [q for t, q in g.spy.states if t <= first_t][-1]
    before = [q for t, q, kp in g.spy.commands if t < paused and kp > 0][-1]
    print(f"\nstate outage: damping {1000 * damped:.0f} ms after it; first PD target "
          f"{np.abs(first_q - measured).max():.3f} rad from the measured pose (the old target was "
          f"{np.abs(before - measured).max():.3f} rad from it)")
    assert np.abs(first_q - measured).max() <= 0.1  # a damped robot moves: the spy's state is ms older
    # and it moves off gradually: 50 ms into the ramp (of ≥ RAMP_S) it is still near where it started
    early = [q for t, q, _ in pd if t - first_t <= 0.05]
    assert max(np.abs(q - first_q).max() for q in early) <= 0.3


# ---------------------------------------------------------------------------------------------- the robot node alone


@pytest.fixture()
def robot_alone(setup):
    """The robot node (sim backend) in a thread of this process; commands, control and a state reader here."""
    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=TIMING, max_step=0.5, record=True, ramp_s=RAMP_S)
    robot = build_nodes(cfg)[0]
    states = Subscriber("test ← state", graph.state, MsgType.STATE, robot.faults, timeout_s=1.0)
    runtime = Runtime([robot], processes=False, start_timeout_s=30)
    runtime.start()
    commands = Publisher(graph.command)
    control_pub = Publisher(graph.control, bind=False)
    assert wait_for(commands.has_subscriber, 5) is not None
    yield SimpleNamespace(robot=robot, runtime=runtime, commands=commands, control=control_pub, cfg=cfg,
                          graph=graph, states=states)
    runtime.stop()
    for sock in (commands, control_pub, states):
        sock.close()


def stream(g, target: np.ndarray, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        g.commands.send(MsgType.COMMAND, [target])
        time.sleep(0.02)


def test_hold_ramps_to_its_end_then_onto_the_first_target_without_a_jump(robot_alone):
    g, c = robot_alone, robot_alone.robot.backend.model.contract
    default = np.asarray(c.robot.default_pos)
    lo, hi = g.robot.backend.model.joint_limits.T
    # 0.4 rad from the pose: sent in one tick before (within the rate limit, 0.5); here ramped over RAMP_S
    # (1.33 rad/s, under the ramp's rate limit, so the ramp ends on the target itself)
    first = np.clip(default + 0.4, lo, hi)
    began = g.robot.modes[0][0]
    stream(g, first, 2 * RAMP_S + 1.0)
    modes = [(t - began, m) for t, m in g.robot.modes]
    assert [m for _, m in modes] == [Mode.HOLD, Mode.RAMP, Mode.RUN], modes
    assert modes[1][0] >= RAMP_S - 0.05, f"HOLD's ramp cut short: RAMP after {modes[1][0]:.2f} s"
    targets = [t for _, t in g.robot.backend.received if t is not None]
    steps = np.abs(np.diff(np.array(targets), axis=0)).max(axis=1)
    assert steps.max() <= 0.4 / RAMP_S * 0.05, f"a jump of {steps.max():.3f} rad"  # the ramp's speed × a late tick
    np.testing.assert_allclose(targets[-1], first, atol=1e-9)
    assert g.robot.faults.count("robot: invalid") == 0


def test_targets_are_clamped_to_the_joint_range(robot_alone):
    g, c = robot_alone, robot_alone.robot.backend.model.contract
    lo, hi = g.robot.backend.model.joint_limits.T
    beyond = np.clip(np.asarray(c.robot.default_pos), lo, hi)
    j = int(np.argmax(g.robot.limits.upper - hi))
    assert g.robot.limits.upper[j] > hi[j] + 1e-3  # the policy can reach beyond joint j's range
    beyond[j] = (hi[j] + g.robot.limits.upper[j]) / 2  # accepted (within the reach), outside the joint range
    stream(g, beyond, 2 * RAMP_S + 1.0)
    assert g.robot.mode == Mode.RUN
    sent = np.array([t for _, t in g.robot.backend.received if t is not None])
    assert (sent <= hi + 1e-9).all() and (sent >= lo - 1e-9).all()
    assert sent[-1][j] == pytest.approx(hi[j])


def test_nan_future_and_oversized_messages_are_dropped_and_the_node_lives_on(robot_alone):
    g = robot_alone
    raw = g.commands.socket  # the command link's own socket, sending bytes the Publisher would never make
    target = np.asarray(g.robot.backend.default_pos)
    for stamp in (float("nan"), time.monotonic() + 3600.0):
        raw.send(encode(MsgType.COMMAND, 10**6, stamp, [target], epoch=7))
    assert wait_for(lambda: g.robot.faults.count("robot ← command: corrupt") >= 1
                    and g.robot.faults.count("robot ← command: from the future") >= 1, 3.0) is not None, \
        g.robot.faults.summary()
    stream(g, target, 2 * RAMP_S + 1.0)
    assert g.robot.mode == Mode.RUN and not g.runtime.dead()  # still running, status still sent
    # four 64 MiB messages on the control port (the robot binds it; anyone local may connect), then an e-stop
    flood_context = zmq.Context()  # its own I/O thread, as another process would have
    flood = flood_context.socket(zmq.PUB)
    flood.connect(g.graph.control)
    try:
        time.sleep(0.3)
        for _ in range(4):
            flood.send(b"\0" * (64 << 20), copy=False)
        g.control.send(MsgType.CONTROL, text={"op": "estop", "by": "test"})
        took = wait_for(lambda: g.robot.mode == Mode.ESTOP, 5.0)
    finally:
        flood.close(0)
        flood_context.term()
    print(f"\ne-stop {1000 * (took if took is not None else np.inf):.0f} ms after 4 × 64 MiB on the control port "
          f"(limit {MAX_MESSAGE_BYTES >> 20} MiB per message)")
    assert took is not None and took <= SLACK_S
    g.states.poll(0.0)
    assert wait_for(lambda: g.states.poll(0.05), 2.0) is not None


def test_release_and_push_need_the_runs_key(robot_alone):
    g = robot_alone
    stream(g, np.asarray(g.robot.backend.default_pos), 2 * RAMP_S + 0.5)
    g.control.send(MsgType.CONTROL, text={"op": "estop", "by": "a local tool"})  # anyone may stop
    assert wait_for(lambda: g.robot.mode == Mode.ESTOP, 2.0) is not None
    forged = [{"op": "release"}, control.sign(control.new_key(), "release"),
              {**control.sign(g.cfg.control_key, "release"), "by": "tampered"}]
    old = {"op": "release", "stamp": time.time() - 60}
    forged.append(old | {"mac": control._mac(g.cfg.control_key, old)})
    refused = g.robot.faults.count("robot: invalid control")
    for text in forged:
        g.control.send(MsgType.CONTROL, text=text)
    assert wait_for(lambda: g.robot.faults.count("robot: invalid control") >= refused + 4, 2.0) is not None
    assert g.robot.mode == Mode.ESTOP
    for push in ({"lin_vel": [1e4, 0, 0]}, {"ang_vel": [0, 0, 1e9]}, {"lin_vel": [0, 0]}):
        g.control.send(MsgType.CONTROL, text=control.sign(g.cfg.control_key, "push", **push))
    assert wait_for(lambda: g.robot.faults.count("robot: invalid control") >= refused + 7, 2.0) is not None
    qvel = g.robot.backend.data.qvel[:6].copy()
    assert np.abs(qvel).max() < 100
    g.control.send(MsgType.CONTROL, text=control.sign(g.cfg.control_key, "release"))
    assert wait_for(lambda: g.robot.mode == Mode.DAMP, 2.0) is not None


def test_a_stale_heartbeat_ends_the_nodes_and_damps(robot_alone):
    g = robot_alone
    stream(g, np.asarray(g.robot.backend.default_pos), 2 * RAMP_S + 0.5)
    assert g.robot.mode == Mode.RUN
    g.runtime._beating.set()  # the main process's heartbeat stops (as if it hung)
    took = wait_for(lambda: not g.runtime.workers[0].is_alive(), 5.0)
    assert took is not None, "the robot node outlived its heartbeat"
    assert g.robot.faults.count("robot: orphaned") == 1
    assert g.robot.backend.received[-1][1] is None  # damped as it ended


# ---------------------------------------------------------------------------------------------- messages and contract


def test_hostile_status_messages_neither_crash_nor_inject_markup(setup):
    from rich.console import Console

    from ufo_core.cli.deploy import _line

    graph = free_graph()
    supervisor = Supervisor(graph, control.new_key())
    sender = Publisher(graph.status, bind=False)
    try:
        good = {"node": "robot", "mode": "[/bogus]", "faults": {"[red]x": 1}, "proc_ms": {"p50": 1.0, "p99": 2.0}}
        hostile = [{"node": "robot"}, {"node": "nobody", "faults": {}},
                   {"node": "robot", "faults": {"a": "many"}, "proc_ms": {"p50": 0, "p99": 0}}]

        def delivered() -> bool:  # sent until the link is up (a message sent before that is lost)
            for text in [*hostile, good]:
                sender.send(MsgType.STATUS, text=text)
            return "robot" in supervisor.poll(0.05)
        assert wait_for(delivered, 5.0) is not None
        assert supervisor.faults.count("supervisor: invalid status") >= 3
        assert set(supervisor.statuses) == {"robot"} and supervisor.statuses["robot"]["mode"] == "[/bogus]"
        console = Console(record=True, width=400)
        console.print(_line(supervisor.statuses, time.monotonic()))
        rendered = console.export_text()
        assert "[/bogus]" in rendered and "[red]x" in rendered
    finally:
        sender.close()
        supervisor.close()


def tampered_export(setup, tmp_path: Path, edit) -> Path:
    export = tmp_path / "export"
    export.mkdir()
    for f in setup.export.iterdir():
        (export / f.name).symlink_to(f)
    data = json.loads((setup.export / CONTRACT_FILE).read_text())
    edit(data)
    (export / CONTRACT_FILE).unlink()
    (export / CONTRACT_FILE).write_text(json.dumps(data))
    return export


@pytest.mark.parametrize("case, match", [
    ("kd", r"robot\.kd: joint .* export -"),  # a negative Kd: refused by the contract's own checks
    ("kp x 100", r"robot\.kp: joint .*export .*robot"),
    ("clip", r"action\.clip: export 1000"),
    ("control_hz", r"whole multiple"),
])
def test_a_contract_that_disagrees_with_the_robot_is_refused_by_every_node(setup, tmp_path, case, match):
    def edit(d):
        if case == "kd":
            d["robot"]["kd"] = [-2 * v for v in d["robot"]["kd"]]
        elif case == "kp x 100":
            d["robot"]["kp"] = [100 * v for v in d["robot"]["kp"]]
        elif case == "clip":
            d["action"]["clip"] = 1000.0
        else:
            d["control"]["control_hz"] = 500.0
    export = tampered_export(setup, tmp_path, edit)
    if case in ("kd", "control_hz"):
        match = match if case == "control_hz" else r"robot\.kd: joint #0 has -"
        with pytest.raises(ContractError, match=match):
            Contract.read(export / CONTRACT_FILE)
        return
    with pytest.raises(ContractError, match=match):
        build_nodes(DeployConfig(export=export, model=setup.model, source=f"file:{setup.motion}",
                                 graph=free_graph(), timing=TIMING))
    # and in a node process's own start-up, for a graph configured before the export changed
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=free_graph(),
                       timing=TIMING)
    policy = build_nodes(cfg)[1]
    policy.verify = lambda: DeployModel(setup.model, Contract.read(export / CONTRACT_FILE))
    with pytest.raises(StartupError, match=r"(?s)node 'policy' ended.*" + match):
        Runtime([policy], processes=False, start_timeout_s=20).start()


def test_a_taken_port_is_one_line_naming_it_and_the_option(setup):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        graph = Graph.tcp(base_port=port - 5)  # the status port is the sixth
        with pytest.raises(PortInUse, match=rf"port {port} .* is in use .*--base-port"):
            Supervisor(graph, control.new_key())
    finally:
        taken.close()


def test_the_control_port_bound_beyond_loopback_takes_an_e_stop_and_a_keyed_release(setup, tmp_path):
    """`--control-host` with `--control-key-file`: the robot's control port also listens on another address
    (here 127.0.0.2, as a second machine would reach the robot's NIC); an e-stop from there is obeyed, and a
    release signed with the key file's key is too."""
    key_file = tmp_path / "control.key"
    key = control.read_key(key_file)
    assert oct(key_file.stat().st_mode & 0o777) == "0o600" and control.read_key(key_file) == key
    base = free_base_port()
    graph = Graph.tcp(base_port=base, control_host="127.0.0.2")
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=TIMING, record=True, ramp_s=RAMP_S, control_key=key)
    robot = build_nodes(cfg)[0]
    states = Subscriber("test ← state", graph.state, MsgType.STATE, robot.faults, timeout_s=1.0)
    remote = Publisher(f"tcp://127.0.0.2:{base + 4}", bind=False)
    try:
        with Runtime([robot], processes=False, start_timeout_s=30):
            def estopped() -> bool:  # sent until the connection is up (a message sent before it is lost)
                if robot.mode == Mode.ESTOP:
                    return True
                remote.send(MsgType.CONTROL, text={"op": "estop", "by": "second machine"})
                return False
            assert wait_for(estopped, 5.0) is not None
            remote.send(MsgType.CONTROL, text=control.sign(control.read_key(key_file), "release"))
            assert wait_for(lambda: robot.mode == Mode.DAMP, 2.0) is not None
    finally:
        remote.close()
        states.close()
