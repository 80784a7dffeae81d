"""The deploy runtime on a real tiny FB export, on loopback: the full node graph against the sim robot.

- End to end: a motion file played through source → encoder → policy → robot for 10 s of simulated time in
  lockstep matches an in-process rollout of the same policy, z sequence and initial state (tolerance
  `E2E_TOL`); and 10 s in real time runs at the control rate (median within ±10 %) with no safety fault, its
  latencies per node reported.
- Faults, one running graph, each bounded in time: the source killed mid-stream; command packets dropped,
  delayed, duplicated, reordered, corrupted and out of limits; NaN and out-of-range actions; a stalled policy;
  the e-stop by message and by keyboard (a pseudo-terminal). Each asserts that the robot backend receives only
  valid commands, reaches damping within the timeout (where the fault deserves it) and recovers after.
- The numpy observations and the sim robot agree with the training environment; the runtime runs with torch
  (and pydantic, the training code) unimportable.
"""

from __future__ import annotations

import functools
import os
import socket
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch
import zmq

from tests.import_blocker import UFO_TRAINING, blocking
from ufo_core.deploy.contract import CONTRACT_FILE, Contract
from ufo_core.deploy.encoder_node import FrameEncoder, load_encoder
from ufo_core.deploy.keyboard import Keyboard
from ufo_core.deploy.link import Publisher, context
from ufo_core.deploy.motion_file import read_frames, read_poses
from ufo_core.deploy.node import Graph, Timing
from ufo_core.deploy.observation import ObservationBuilder, body_terms
from ufo_core.deploy.policy_node import PolicyNode, load_policy
from ufo_core.deploy.prepare import write_deploy_model
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.runtime import DeployConfig, Runtime, StartupError, Supervisor, build_nodes
from ufo_core.deploy.safety import Mode, SafetyLimits, check_command
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.deploy.source import goal_frames, motion_frames
from ufo_core.deploy.wire import HEADER_SIZE, MsgType, decode
from ufo_core.eval.trained import TrainedRun
from ufo_core.export.run import export_run
from ufo_core.registry import get_registry
from ufo_core.robot import simplify
from ufo_core.train import trainer as trainer_module
from ufo_core.train.config import resolve_run_config
from ufo_core.train.trainer import Trainer

SMALL = ["agent.normalizer_momentum=0.5", "env.num_envs=2", "env.threads=1", "train.seed_steps=128",
         "train.update_every=128", "train.num_updates=1", "train.buffer_size=1024", "train.log_every=256",
         "train.checkpoint_every=256", "train.tensorboard=false", "train.env_steps=256", "agent.batch_size=32",
         "agent.z_dim=16", "agent.critic.hidden=16", "agent.aux_critic.hidden=16", "agent.actor.hidden=32",
         "agent.discriminator.hidden=16", "agent.rollout_expert_length=8", "agent.update_z_every_step=10",
         "agent.forward.hidden=16", "agent.backward.hidden=16"]
E2E_STEPS = 500  # 10 s at 50 Hz
E2E_TOL = 1e-6  # rad / m: lockstep and in-process differ in no computation, only in transport
#: Fault tests: watchdog timeout and staleness limit (generous for a loaded 2-core machine), and the slack
#: allowed on top of a timeout before damping must be seen.
TIMING = Timing(timeout_s=0.2, max_age_s=0.1)
SLACK_S = 0.5
RECOVER_S = 3.0
RAMP_S = 0.3  # fault tests: a short ramp (and a fast ramp rate), so that recovery through RAMP stays within RECOVER_S


def free_graph() -> Graph:
    ports = []
    sockets = [socket.socket() for _ in range(6)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
        ports.append(s.getsockname()[1])
    for s in sockets:
        s.close()
    return Graph(*[f"tcp://127.0.0.1:{p}" for p in ports])


def deploy_setup(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """A tiny trained FB run, its export, the deploy model bundle, and a 4 s motion file (the run's own first
    training clip's frames would do as well; a smooth synthetic one keeps the file small). Built once per test
    session, under the session's base temporary folder, and shared by the deploy test modules."""
    root = tmp_path_factory.getbasetemp() / "deploy-shared"
    built = root / "built"
    if not built.is_file():
        root.mkdir(exist_ok=True)
        torch.set_num_threads(1)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(trainer_module, "plot_learning_curves", lambda *args, **kwargs: None)
            mp.setattr(simplify, "simplify_collisions", functools.lru_cache(simplify.simplify_collisions))
            agent_cls = get_registry().agent("fb")
            cfg = resolve_run_config(algo="fb", robot="g1", preset="tiny", presets=agent_cls.presets(),
                                     agent_config=agent_cls.Config, sets=SMALL)
            Trainer(cfg, root / "run", agent_cls).run()
            export, contract = export_run(root / "run")
            write_deploy_model(contract, root / "robot.npz")
        n, steps = len(contract.robot.joint_names), 200
        t = np.arange(steps) / 50.0
        joint_pos = np.asarray(contract.robot.default_pos) + 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None] \
            * np.linspace(-1, 1, n)
        root_pos = np.stack([0.1 * t, 0 * t, 0.78 + 0.02 * np.sin(t)], axis=1)
        yaw = 0.2 * t
        root_quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
        # a RobotState NPZ as training reads it: quaternion x y z w, joints as dof_pos
        np.savez(root / "motion.npz", root_pos=root_pos, root_quat=root_quat[:, [1, 2, 3, 0]], dof_pos=joint_pos,
                 fps=50.0)
        built.write_text(str(export))
    export = Path(built.read_text())
    return SimpleNamespace(root=root, run=root / "run", export=export, contract=Contract.read(export / CONTRACT_FILE),
                           model=root / "robot.npz", motion=root / "motion.npz")


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> SimpleNamespace:
    return deploy_setup(tmp_path_factory)


def valid_sequence(received: list, limits: SafetyLimits) -> None:
    """Every target the backend received passes the safety check against the previous one (a damping entry,
    None, resets the reference: the robot node checks a resumed command against the measured pose)."""
    previous = None
    for _, target in received:
        if target is None:
            previous = None
            continue
        assert check_command(target, limits, previous) is None
        previous = target


# ---------------------------------------------------------------------------------------------- end to end


def in_process_rollout(setup, steps: int) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """The same policy, frames and initial state without the runtime: what lockstep must reproduce. Values
    are rounded to float32 where the wire carries them (frames, z, state, targets)."""
    f32 = lambda x: np.asarray(x, dtype=np.float32).astype(np.float64)  # noqa: E731
    c = setup.contract
    model = DeployModel(setup.model, c)
    robot = SimRobot(model, record=True)
    frames = motion_frames(*read_frames(setup.motion, c), c.control.control_hz)
    encode, policy = FrameEncoder(c, model, load_encoder(setup.export)), load_policy(setup.export)
    obs = ObservationBuilder(c)
    keys = tuple(p.name for p in c.policy.inputs if p.name != "z")
    zs = []
    for k in range(steps):
        z = f32(encode([f32(a) for a in frames.row(min(k, len(frames) - 1))]))
        zs.append(z)
        s = {key: f32(v) for key, v in robot.state().items()}
        action = np.asarray(policy(obs.robot(s["joint_pos"], s["joint_vel"], s["root_quat"], s["base_ang_vel"], keys),
                                   z.astype(np.float32)), dtype=np.float64)
        robot.command(f32(c.joint_targets(action)))
        obs.set_action(np.clip(action, -1, 1) * c.action.clip)
        for _ in range(robot.decimation):
            robot.advance()
    return robot.trajectory, [r[1] for r in robot.received], zs


def test_end_to_end_lockstep_matches_in_process_rollout(setup):
    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       # lockstep is deterministic: wide staleness and timeouts so that a loaded CI machine
                       # (slow, not faulty) never trips them
                       timing=Timing(lockstep=True, timeout_s=5.0, max_age_s=5.0, lockstep_timeout_s=30.0),
                       # unclamped, as training sends its targets (clamping is checked in test_deploy_safety)
                       max_step=100.0, record=True, clamp=False)
    nodes = build_nodes(cfg)
    robot = nodes[0]
    latents = []
    spy = context().socket(zmq.SUB)  # the z sequence as the policy received it
    spy.setsockopt(zmq.SUBSCRIBE, b"")
    spy.connect(graph.latent)
    with Runtime(nodes, processes=False):
        deadline = time.monotonic() + 240
        while robot.step_index < E2E_STEPS and time.monotonic() < deadline:
            if spy.poll(50):
                latents.append(decode(spy.recv()))
    spy.close(0)
    assert robot.step_index >= E2E_STEPS, "lockstep runtime too slow or stuck"
    assert all(n.faults.summary() == {} for n in nodes), [n.faults.summary() for n in nodes]
    trajectory, targets, zs = in_process_rollout(setup, E2E_STEPS)
    runtime_trajectory = np.array(robot.backend.trajectory[:E2E_STEPS])
    runtime_targets = np.array([r[1] for r in robot.backend.received[:E2E_STEPS]])
    error = np.abs(runtime_trajectory - np.array(trajectory)).max()
    print(f"\nlockstep vs in-process over {E2E_STEPS} steps: max |Δqpos| {error:.2e}, "
          f"max |Δtarget| {np.abs(runtime_targets - np.array(targets)).max():.2e}")
    assert error <= E2E_TOL
    np.testing.assert_allclose(runtime_targets, np.array(targets), atol=E2E_TOL)
    by_step = {int(m.ref): m.arrays[0] for m in latents}
    np.testing.assert_allclose(np.array([by_step[k] for k in sorted(by_step) if k < E2E_STEPS]),
                               np.array(zs)[sorted(k for k in by_step if k < E2E_STEPS)], atol=1e-6)


def test_end_to_end_real_time_rates_and_latency(setup):
    """10 s in real time: rates (counted over the last second) within ±10 % of 50 Hz; latency percentiles
    reported; HOLD, then the ramp onto the policy's first target, then RUN."""
    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=TIMING, max_step=100.0, record=True, loop=True, ramp_s=RAMP_S)
    nodes = build_nodes(cfg)
    supervisor = Supervisor(graph, cfg.control_key)
    try:
        with Runtime(nodes, processes=False):
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                supervisor.poll(0.1)
    finally:
        supervisor.close()
    robot, limits = nodes[0], nodes[0].limits
    valid_sequence(robot.backend.received, limits)
    assert robot.mode == Mode.RUN and [m for _, m in robot.modes] == [Mode.HOLD, Mode.RAMP, Mode.RUN]
    assert robot.faults.count("robot: invalid") == 0 and robot.faults.count("robot: command timeout") == 0
    print("\nnode      input Hz   link latency p50/p99 ms   processing p50/p99 ms   faults")
    for name, status in supervisor.statuses.items():
        lat, proc = status.get("latency_ms", {}), status["proc_ms"]
        print(f"{name:9} {status.get('rate_hz', 0):7.1f}   {lat.get('p50', 0):8.2f} / {lat.get('p99', 0):6.2f}"
              f"          {proc['p50']:6.2f} / {proc['p99']:6.2f}        {status['faults']}")
    for name in ("robot", "policy", "encoder"):
        assert abs(supervisor.statuses[name]["rate_hz"] - 50.0) <= 5.0, (name, supervisor.statuses[name])
    assert robot.backend.received[-1][1] is None  # the robot node damped as it stopped


def test_goal_poses_end_to_end_in_lockstep(setup):
    """Two goal poses held 0.4 s (20 steps) each through the full runtime: every latent the policy receives is
    the encoder's z of its step's goal (the last goal once they are done), the two goals' latents differ, and
    the robot runs every step with no fault."""
    c, steps, hold = setup.contract, 60, 0.4
    default = np.asarray(c.robot.default_pos)
    goals = setup.root / "goals.npz"
    np.savez(goals, root_pos=[[0.0, 0.0, 0.78], [0.0, 0.0, 0.74]], root_quat=[[0.0, 0, 0, 1]] * 2,  # x y z w
             dof_pos=[default, default + 0.2 * np.linspace(-1, 1, len(default))])
    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"goal:{goals}", graph=graph,
                       timing=Timing(lockstep=True, timeout_s=5.0, max_age_s=5.0, lockstep_timeout_s=30.0),
                       max_step=100.0, goal_hold_s=hold, record=True)
    nodes = build_nodes(cfg)
    robot = nodes[0]
    spy = context().socket(zmq.SUB)
    spy.setsockopt(zmq.SUBSCRIBE, b"")
    spy.connect(graph.latent)
    latents = {}
    with Runtime(nodes, processes=False):
        deadline = time.monotonic() + 60
        while robot.step_index < steps and time.monotonic() < deadline:
            if spy.poll(50):
                msg = decode(spy.recv())
                latents[int(msg.ref)] = msg.arrays[0]
    spy.close(0)
    assert robot.step_index >= steps, "lockstep runtime too slow or stuck"
    assert all(n.faults.summary() == {} for n in nodes), [n.faults.summary() for n in nodes]
    received = robot.backend.received
    assert len(received) >= steps and all(t is not None for _, t in received[:steps])
    f32 = lambda x: np.asarray(x, dtype=np.float32).astype(np.float64)  # noqa: E731
    frames = goal_frames(*read_poses(goals, c), c.control.control_hz, hold)
    encode = FrameEncoder(c, DeployModel(setup.model, c), load_encoder(setup.export))
    expected = {k: f32(encode([f32(a) for a in frames.row(min(k, len(frames) - 1))])) for k in latents if k < steps}
    assert len(expected) >= steps - 5  # the spy may join after the first steps
    for k, z in expected.items():
        np.testing.assert_allclose(latents[k], z, atol=1e-6, err_msg=f"step {k}")
    assert np.abs(expected[max(k for k in expected if k < 20)] - expected[max(expected)]).max() > 1e-3


def test_teleop_stream_end_to_end_in_real_time(setup):
    """A teleop sender publishing poses only, at 50 Hz: the source relays every frame with velocities
    differentiated from the previous one (checked against the motion's), the robot runs on it with no safety
    fault, and when the sender stops the robot damps within both timeouts."""
    c = setup.contract
    default = np.asarray(c.robot.default_pos)
    address = free_graph().frames
    sender, stop = Publisher(address), threading.Event()

    def pose(t: float) -> list[np.ndarray]:
        return [np.array([0.2 * t, 0.0, 0.78]), np.array([1.0, 0.0, 0.0, 0.0]),
                default + 0.1 * np.sin(2 * np.pi * 0.5 * t) * np.linspace(-1, 1, len(default))]

    def send() -> None:
        start = next_at = time.monotonic()
        while not stop.is_set():
            next_at += 0.02
            time.sleep(max(0.0, next_at - time.monotonic()))
            sender.send(MsgType.FRAME, pose(time.monotonic() - start))

    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"teleop:{address}", graph=graph,
                       timing=TIMING, max_step=100.0, record=True, ramp_s=RAMP_S)
    nodes = build_nodes(cfg)
    robot, encoder = nodes[0], nodes[2]
    spy = context().socket(zmq.SUB)
    spy.setsockopt(zmq.SUBSCRIBE, b"")
    spy.connect(graph.frames)
    relayed = []
    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    try:
        with Runtime(nodes, processes=False):
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                if spy.poll(50):
                    relayed.append(decode(spy.recv()))
            rate = encoder.frames.meter.rate()
            stopped_at = time.monotonic()
            stop.set()
            took = wait_for(lambda: robot.mode == Mode.DAMP, 2 * TIMING.timeout_s + SLACK_S + 1.0)
    finally:
        stop.set()
        thread.join(2)
        sender.close()
        spy.close(0)
    print(f"\nteleop: {len(relayed)} frames relayed in 3 s, encoder input {rate:.1f} Hz; damping "
          f"{1000 * (took if took is not None else np.inf):.0f} ms after the sender stopped")
    assert abs(rate - 50.0) <= 5.0 and len(relayed) >= 100
    assert [m for _, m in robot.modes][:3] == [Mode.HOLD, Mode.RAMP, Mode.RUN]
    assert robot.faults.count("robot: invalid") == 0
    valid_sequence(robot.backend.received, robot.limits)
    velocities = np.array([m.arrays[3] for m in relayed[5:]])  # after the first frame (no previous: zero)
    np.testing.assert_allclose(np.median(velocities, axis=0), [0.2, 0.0, 0.0], atol=0.01)
    # A backward difference over ~20 ms against the motion's derivative. The sender stamps a frame just after
    # computing its pose; a sender descheduled in between (a loaded CI machine) skews that frame's dt, so the
    # check is on the median frame and on 90 % of frames, with the worst printed
    errors = []
    for m in relayed[5:]:
        t = m.arrays[0][0] / 0.2  # the motion's time, from its root position
        expected = 0.1 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t) * np.linspace(-1, 1, len(default))
        errors.append(np.abs(m.arrays[5] - expected).max())
    print(f"teleop joint velocities: error median {np.median(errors):.4f}, p90 {np.percentile(errors, 90):.4f}, "
          f"max {np.max(errors):.4f} rad/s")
    assert np.median(errors) <= 0.012 and np.percentile(errors, 90) <= 0.02  # truncation error alone: ≤ 0.01
    assert took is not None and time.monotonic() - stopped_at < 10
    assert took <= 2 * TIMING.timeout_s + SLACK_S, f"damping {took:.2f} s after the teleop sender stopped"


def test_start_up_waits_for_every_link_and_names_the_node_that_did_not_come_up(setup):
    """Without the robot node nobody subscribes to the policy's command link: the start fails within its
    timeout, naming the policy node and the link it waits on, and stops the nodes that did come up."""
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=free_graph(),
                       timing=TIMING, max_step=100.0)
    _, policy, encoder, source = build_nodes(cfg)
    runtime = Runtime([policy, encoder, source], processes=False, start_timeout_s=3.0)
    start = time.monotonic()
    with pytest.raises(StartupError, match=r"node 'policy' is not up after 3 s: waiting for the robot node to "
                                           r"subscribe to its command link \(tcp://127\.0\.0\.1:\d+\)"):
        runtime.start()
    assert time.monotonic() - start < 3.0 + 5.0
    assert wait_for(lambda: len(runtime.dead()) == 3, 5.0) is not None, "nodes left running"
    assert encoder.ready.is_set() and source.ready.is_set() and not policy.ready.is_set()


# ---------------------------------------------------------------------------------------------- faults


class FaultyLink:
    """A proxy on the command link (policy → robot) that passes packets or drops, delays, duplicates,
    reorders, corrupts them or rewrites their targets out of the limits."""

    def __init__(self, upstream: str, downstream: str):
        self.mode = "pass"
        self.sub = context().socket(zmq.SUB)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.connect(upstream)
        self.pub = context().socket(zmq.PUB)
        self.pub.bind(downstream)
        self.stop = threading.Event()
        self.held: list[tuple[float, bytes]] = []
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.stop.is_set():
            if self.sub.poll(5):
                self.handle(self.sub.recv())
            now = time.monotonic()
            while self.held and self.mode != "reorder" and (self.mode != "delay" or now - self.held[0][0] > 0.3):
                self.pub.send(self.held.pop(0)[1])
        self.sub.close(0)
        self.pub.close(0)

    def handle(self, data: bytes) -> None:
        mode = self.mode
        if mode == "drop":
            return
        if mode == "delay":
            self.held.append((time.monotonic(), data))
        elif mode == "duplicate":
            self.pub.send(data)
            self.pub.send(data)
        elif mode == "reorder":
            if not self.held:
                self.held.append((0.0, data))
            else:  # the newer packet first, then the older one
                self.pub.send(data)
                self.pub.send(self.held.pop()[1])
        elif mode == "corrupt":
            self.pub.send(data[:HEADER_SIZE + 5] + bytes([data[HEADER_SIZE + 5] ^ 0xFF]) + data[HEADER_SIZE + 6:])
        elif mode == "outlimit":
            head, payload = bytearray(data[:HEADER_SIZE]), bytearray(data[HEADER_SIZE:])
            payload[4:8] = np.float32(50.0).tobytes()  # joint 0's target: 50 rad
            head[-4:] = zlib.crc32(payload).to_bytes(4, "little")  # a valid packet carrying an invalid command
            self.pub.send(bytes(head + payload))
        else:
            self.pub.send(data)


class FlakyPolicy:
    """The export's policy, or NaN, out-of-range actions or a stall while `mode` says so."""

    def __init__(self, export: Path):
        self.policy, self.mode = load_policy(export), "pass"

    def __call__(self, obs, z):
        action = self.policy(obs, z)
        if self.mode == "nan":
            return np.full_like(action, np.nan)
        if self.mode == "outrange":
            return np.full_like(action, 3.0)
        if self.mode == "stall":
            time.sleep(0.05)
            while self.mode == "stall":
                time.sleep(0.01)
        return action


@pytest.fixture(scope="module")
def loop(setup):
    """The graph running in real time with a faulty command link and a flaky policy; the source restartable."""
    graph = free_graph()
    policy_graph = Graph(**{**graph.__dict__, "command": free_graph().command})
    link = FaultyLink(policy_graph.command, graph.command)
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=TIMING, max_step=100.0, record=True, loop=True, ramp_s=RAMP_S, ramp_rate=50.0)
    robot, _, encoder, source = build_nodes(cfg)
    flaky = FlakyPolicy(setup.export)
    policy = PolicyNode(policy_graph, TIMING, setup.contract, lambda: flaky, robot.limits)
    runtime = Runtime([robot, policy, encoder], processes=False)
    source_run = Runtime([source], processes=False)
    supervisor = Supervisor(graph, cfg.control_key)
    runtime.start()
    source_run.start()
    for node in (robot, policy, encoder, source):
        assert node.ready.wait(30), f"{node.name} did not start"
    state = SimpleNamespace(robot=robot, policy=policy, link=link, flaky=flaky, supervisor=supervisor,
                            source=source_run, graph=graph, cfg=cfg)
    yield state
    state.source.stop()
    runtime.stop()
    link.stop.set()
    link.thread.join(2)
    supervisor.close()


def wait_for(predicate, timeout_s: float) -> float | None:
    """Seconds until `predicate()` held, or None after `timeout_s`."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if predicate():
            return time.monotonic() - start
        time.sleep(0.005)
    return None


def fault_cycle(loop, start_fault, end_fault, *, damp_within: float | None, expect: Mode = Mode.DAMP) -> None:
    robot = loop.robot
    assert wait_for(lambda: robot.mode == Mode.RUN, RECOVER_S + 5) is not None, "not running before the fault"
    wait_for(lambda: False, 0.3)
    before = len(robot.backend.received)
    start_fault()
    if damp_within is None:
        assert wait_for(lambda: robot.mode != Mode.RUN, 1.0) is None, "damped although commands kept flowing"
    else:
        took = wait_for(lambda: robot.mode == expect, damp_within)
        assert took is not None, f"no {expect.name} within {damp_within:.2f} s"
    end_fault()
    assert wait_for(lambda: robot.mode == Mode.RUN, RECOVER_S) is not None, "did not recover"
    assert len(robot.backend.received) > before
    valid_sequence(robot.backend.received, robot.limits)


def link_fault(mode: str):
    def fault(loop):
        def start():
            loop.link.mode = mode

        def end():
            loop.link.mode = "pass"
        return start, end
    return fault


@pytest.mark.parametrize("mode, damps", [("drop", True), ("delay", True), ("corrupt", True), ("outlimit", True),
                                         ("duplicate", False), ("reorder", False)])
def test_command_link_faults(loop, mode, damps):
    """Lost, stale (delayed 300 ms > max age), corrupt and out-of-limit commands never reach the backend and
    damp the robot within the timeout; duplicates and reordered packets are dropped without damping."""
    dropped = loop.robot.commands.dropped + loop.robot.faults.count("robot: invalid")
    start, end = link_fault(mode)(loop)
    fault_cycle(loop, start, end, damp_within=TIMING.timeout_s + SLACK_S if damps else None)
    if mode != "drop":
        assert loop.robot.commands.dropped + loop.robot.faults.count("robot: invalid") > dropped


@pytest.mark.parametrize("mode", ["nan", "outrange", "stall"])
def test_policy_faults(loop, mode):
    """NaN and out-of-range actions are refused by the policy node (nothing is sent); a stalled policy sends
    nothing: either way the robot damps within its timeout, and runs again when the policy does."""
    def start():
        loop.flaky.mode = mode

    def end():
        loop.flaky.mode = "pass"
    refused = loop.policy.faults.count("policy: invalid action")
    fault_cycle(loop, start, end, damp_within=TIMING.timeout_s + SLACK_S)
    if mode != "stall":
        assert loop.policy.faults.count("policy: invalid action") > refused


def test_source_killed_mid_stream(loop):
    """No frames → no live latent → the policy sends nothing → damping within both timeouts; a restarted
    source (a new sender epoch, its sequence numbers from 1 again) is accepted and the robot runs again."""
    def start():
        loop.source.stop()

    def end():
        (source,) = build_nodes(loop.cfg)[3:]
        loop.source = Runtime([source], processes=False)
        loop.source.start()
    fault_cycle(loop, start, end, damp_within=2 * TIMING.timeout_s + SLACK_S)


def test_estop_by_message_latches_until_release(loop):
    fault_cycle(loop, lambda: loop.supervisor.send("estop"), lambda: (time.sleep(0.5), loop.supervisor.send("release")),
                damp_within=SLACK_S, expect=Mode.ESTOP)


def test_estop_by_keyboard_through_a_pty(loop):
    master, slave = os.openpty()
    keyboard = Keyboard(slave, loop.supervisor.send)
    try:
        def press(key: bytes):
            os.write(master, key)
            keyboard.poll(0.2)
        fault_cycle(loop, lambda: press(b" "), lambda: (time.sleep(0.5), press(b"r")), damp_within=SLACK_S,
                    expect=Mode.ESTOP)
        press(b"q")
        assert keyboard.quit
        assert wait_for(lambda: loop.robot.mode == Mode.ESTOP, SLACK_S) is not None
        loop.supervisor.send("release")
    finally:
        keyboard.close()
        os.close(master)
        os.close(slave)


def test_push_by_message_changes_the_root_velocity(loop):
    assert wait_for(lambda: loop.robot.mode == Mode.RUN, RECOVER_S + 5) is not None
    steps = len(loop.robot.backend.trajectory)
    loop.supervisor.send("push", lin_vel=[1.0, 0.0, 0.0])
    assert wait_for(lambda: len(loop.robot.backend.trajectory) > steps + 5, 2.0) is not None
    assert loop.robot.faults.count("robot: invalid control") == 0


def test_garbage_control_is_refused(loop):
    count = loop.robot.faults.count("robot: invalid control")
    loop.supervisor.send("dance")
    assert wait_for(lambda: loop.robot.faults.count("robot: invalid control") > count, 2.0) is not None


# ---------------------------------------------------------------------------------------------- against training


def test_numpy_observations_and_sim_robot_match_the_training_environment(setup):
    """20 control steps with the same actions from the standing pose: the robot's state observations, the
    privileged state of its bodies and the reference observation of a motion frame agree with HumanoidEnv."""
    c = setup.contract
    trained = TrainedRun.open(setup.run, device="cpu")
    env = trained.env(trained.library.split("train"), 1, episode_steps=50, backend="mujoco")
    env_obs = env.reset_to(torch.tensor([0]))
    model = DeployModel(setup.model, c)
    robot, obs = SimRobot(model), ObservationBuilder(c)
    keys = ("state", "last_action", "history_actor")
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = robot.state()
        mine = obs.robot(s["joint_pos"], s["joint_vel"], s["root_quat"], s["base_ang_vel"], keys)
        for k in keys:
            np.testing.assert_allclose(mine[k], env_obs[k][0].numpy(), atol=2e-4, err_msg=k)
        for stage in (mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel):  # mj_step leaves them stale
            stage(model.model, robot.data)
        privileged = np.concatenate(list(body_terms(*model.body_arrays(robot.data)).values()))
        np.testing.assert_allclose(privileged, env_obs["privileged_state"][0].numpy(), atol=2e-4)
        action = rng.uniform(-0.3, 0.3, len(c.robot.joint_names))
        robot.command(c.joint_targets(action))
        obs.set_action(np.clip(action, -1, 1) * c.action.clip)
        for _ in range(robot.decimation):
            robot.advance()
        env_obs = env.step(torch.tensor(action[None], dtype=torch.float32)).obs
    m, f = env.motions, 7
    reference = env.reference_observations(torch.tensor([f]))
    frame = [m.root_pos[f].numpy(), m.root_quat[f].numpy(), m.joint_pos[f].numpy(), m.root_lin_vel[f].numpy(),
             m.root_ang_vel[f].numpy(), m.joint_vel[f].numpy()]
    seen = {}
    FrameEncoder(c, model, lambda o: seen.update(o) or np.zeros(c.latent.dim))(frame)
    for k in seen:
        np.testing.assert_allclose(seen[k], reference[k][0].numpy(), atol=2e-4, err_msg=k)


NO_TORCH = blocking("torch", "pydantic", "yaml", "scipy", "ufo_core.registry", *UFO_TRAINING) + """
import time
from pathlib import Path
from ufo_core.deploy.node import Graph, Timing
from ufo_core.deploy.runtime import DeployConfig, Runtime, build_nodes
graph = Graph(*sys.argv[4:10])
cfg = DeployConfig(export=Path(sys.argv[1]), model=Path(sys.argv[2]), source="file:" + sys.argv[3], graph=graph,
                   timing=Timing(lockstep=True), max_step=100.0)
nodes = build_nodes(cfg)
with Runtime(nodes, processes=False):
    deadline = time.monotonic() + 30
    while nodes[0].step_index < 50 and time.monotonic() < deadline:
        time.sleep(0.05)
print("steps", nodes[0].step_index, "mode", nodes[0].mode.name)
print("loaded", sorted({m.split(".")[0] for m in sys.modules} & {"torch", "pydantic", "yaml", "scipy"}))
"""


def test_the_runtime_runs_without_torch(setup):
    graph = free_graph()
    links = [graph.frames, graph.latent, graph.state, graph.command, graph.control, graph.status]
    out = subprocess.run([sys.executable, "-c", NO_TORCH, str(setup.export), str(setup.model), str(setup.motion),
                          *links], capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert int(lines[-2].split()[1]) >= 50 and lines[-2].endswith("RUN"), out.stdout
    assert lines[-1] == "loaded []"

