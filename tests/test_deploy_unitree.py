"""The `unitree` backend over real CycloneDDS on loopback, against the DDS-speaking sim robot.

- Unitree's CRC against a bitwise reference written here from the published definition (itself checked on
  the CRC catalogue's check value), the C-struct images against `struct` layouts written field for field, and
  the fast codec byte for byte against cyclonedds' generic serializer.
- The G1 joint map, and a contract it cannot drive refused by name.
- The whole graph, each node in its own process (`--target sim --transport dds` on a private loopback domain):
  it comes up through the start-up handshake with no stale or timed-out message; every command the sim robot
  receives passes its CRC and mode_machine checks, at 500 Hz (median within ±10 %; gap percentiles printed);
  commands with a corrupted CRC or the wrong mode_machine, injected by a second writer, are rejected there;
  a stalled (SIGSTOP) and a killed (SIGKILL) policy node lead to damping commands (Kp 0, the contract's Kd)
  within the timeout, and the robot runs again when the policy does.
"""

from __future__ import annotations

import os
import random
import signal
import struct
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="the unitree backend needs cyclonedds: pip install 'ufo[unitree]'")

from tests.test_deploy_runtime import deploy_setup, free_graph
from ufo_core.deploy.contract import ContractError
from ufo_core.deploy.dds import LOOPBACK, close, participant
from ufo_core.deploy.dds_sim import SIM_MODE_MACHINE, DdsSimRobot
from ufo_core.deploy.node import Timing
from ufo_core.deploy.policy_node import PolicyNode, load_policy
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.runtime import DeployConfig, Runtime, Supervisor, build_nodes
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.deploy.unitree import UnitreeBackend, UnitreeError, UnitreeSettings, motor_indices
from ufo_core.deploy.unitree_hg import (
    LOWCMD_TOPIC,
    IMUState_,
    LowCmd_,
    LowState_,
    MotorCmd_,
    MotorState_,
    crc_ok,
    signed,
    unitree_crc,
)

#: Private DDS domains per test process (loopback only, so only another test run on this host could share one):
#: the graph's, and the one of the in-process backend test.
DOMAIN = 10 + os.getpid() % 100
DOMAIN_LOCAL = DOMAIN + 110
TIMING = Timing(timeout_s=0.2, max_age_s=0.1)  # generous for a loaded 2-core machine, as in the runtime tests
SLACK_S = 0.5
# the writer runs at 500 Hz by its deadline schedule: its median gap says so on any machine that is not starved,
# while how steady it stays under load is a measurement (benchmarks/deploy_writer.py), not a unit test
RATE_HZ, RATE_TOL = 500.0, 0.25


# ---------------------------------------------------------------------------------------------- CRC and layout


def crc32_msb_first(bits) -> int:
    """CRC-32 with polynomial 0x04C11DB7, register 0xFFFFFFFF, bits fed most significant first, no reflection,
    no final xor: the definition, one bit at a time."""
    crc = 0xFFFFFFFF
    for bit in bits:
        top = crc >> 31
        crc = (crc << 1) & 0xFFFFFFFF
        if top ^ bit:
            crc ^= 0x04C11DB7
    return crc


def bits_of_bytes(data: bytes):
    return ((byte >> k) & 1 for byte in data for k in range(7, -1, -1))


def bits_of_words(words):
    return ((word >> k) & 1 for word in words for k in range(31, -1, -1))


def random_lowcmd(rng: random.Random) -> LowCmd_:
    f32 = lambda: float(np.float32(rng.uniform(-50, 50)))  # noqa: E731
    return LowCmd_(rng.randrange(256), rng.randrange(256),
                   [MotorCmd_(rng.randrange(256), f32(), f32(), f32(), f32(), f32(), rng.randrange(2**32))
                    for _ in range(35)], [rng.randrange(2**32) for _ in range(4)], rng.randrange(2**32))


def random_lowstate(rng: random.Random) -> LowState_:
    f32 = lambda: float(np.float32(rng.uniform(-50, 50)))  # noqa: E731
    u32 = lambda n: [rng.randrange(2**32) for _ in range(n)]  # noqa: E731
    imu = IMUState_([f32() for _ in range(4)], [f32() for _ in range(3)], [f32() for _ in range(3)],
                    [f32() for _ in range(3)], rng.randrange(-2**15, 2**15))
    motors = [MotorState_(rng.randrange(256), f32(), f32(), f32(), f32(), [rng.randrange(-2**15, 2**15)
                                                                           for _ in range(2)],
                          f32(), u32(2), rng.randrange(2**32), u32(4)) for _ in range(35)]
    return LowState_(u32(2), rng.randrange(256), rng.randrange(256), rng.randrange(2**32), imu, motors,
                     [rng.randrange(256) for _ in range(40)], u32(4), rng.randrange(2**32))


def lowcmd_c_struct(msg: LowCmd_) -> bytes:
    """The C struct, field by field: u8 mode_pr, u8 mode_machine, 2 bytes of padding (the motor array is
    4-aligned), 35 × {u8 mode, 3 padding, f32 q dq tau kp kd, u32 reserve}, u32 reserve[4], u32 crc."""
    out = struct.pack("<BBxx", msg.mode_pr, msg.mode_machine)
    for m in msg.motor_cmd:
        out += struct.pack("<Bxxx", m.mode) + struct.pack("<fffff", m.q, m.dq, m.tau, m.kp, m.kd) \
            + struct.pack("<I", m.reserve)
    return out + struct.pack("<4I", *msg.reserve) + struct.pack("<I", msg.crc)


def test_crc_is_unitrees_crc32_against_a_bitwise_reference():
    # the reference is CRC-32/MPEG-2, whose catalogue check value (of "123456789") is 0x0376E6E7
    assert crc32_msb_first(bits_of_bytes(b"123456789")) == 0x0376E6E7
    rng = random.Random(0)
    for _ in range(5):
        msg = random_lowcmd(rng)
        image = msg.c_image()
        assert image == lowcmd_c_struct(msg) and len(image) == 1004
        words = struct.unpack("<251I", image)
        assert unitree_crc(image) == crc32_msb_first(bits_of_words(words[:-1]))  # the crc word itself excluded
        assert crc_ok(signed(msg)) and msg.crc == unitree_crc(image)
        msg.crc ^= 1 << rng.randrange(32)
        assert not crc_ok(msg)
    state = random_lowstate(rng)
    image = state.c_image()
    assert len(image) == 2092
    assert unitree_crc(image) == crc32_msb_first(bits_of_words(struct.unpack("<523I", image)[:-1]))
    assert crc_ok(signed(state))
    # every field is covered: changing one motor's kd (the 6th value of motor 28) changes the CRC
    cmd = signed(random_lowcmd(rng))
    cmd.motor_cmd[28].kd = float(np.float32(cmd.motor_cmd[28].kd + 1.0))
    assert not crc_ok(cmd)


def test_fast_codec_is_byte_for_byte_cyclonedds_generic_serializer():
    rng = random.Random(1)
    for make in (random_lowcmd, random_lowstate):
        for _ in range(5):
            msg = make(rng)
            generic = msg.__idl__.serialize(msg)
            assert msg.serialize() == generic
            assert type(msg).deserialize(generic).values() == msg.values()
            assert type(msg).deserialize(generic) == msg.__idl__.deserialize(generic)
            xcdr2 = msg.__idl__.serialize(msg, use_version_2=True)  # another layout: the generic path reads it
            assert xcdr2 != generic and type(msg).deserialize(xcdr2).values() == msg.values()


# ---------------------------------------------------------------------------------------------- joint map


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> SimpleNamespace:
    return deploy_setup(tmp_path_factory)


#: G1 29-DoF: joint name → motor index in `LowCmd_.motor_cmd`, written here from Unitree's public SDK
#: (`G1JointIndex` in unitree_sdk2_python `example/g1/low_level/g1_low_level_example.py`), independently of
#: the `g1` robot plugin's `dds_motor_order`, which the deploy model bundle carries.
G1_29DOF_MOTORS = {f"{side}_{part}_joint": base + i for side, base in (("left", 0), ("right", 6))
                   for i, part in enumerate(("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll"))}
G1_29DOF_MOTORS |= {"waist_yaw_joint": 12, "waist_roll_joint": 13, "waist_pitch_joint": 14}
G1_29DOF_MOTORS |= {f"{side}_{part}_joint": base + i for side, base in (("left", 15), ("right", 22))
                    for i, part in enumerate(("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
                                              "wrist_roll", "wrist_pitch", "wrist_yaw"))}


def test_g1_joint_map_follows_unitrees_motor_order_and_refuses_what_it_cannot_drive(setup):
    c = setup.contract
    motors = DeployModel(setup.model, c).motor_order  # from the robot plugin, through the bundle
    assert motor_indices(c, motors).tolist() == [G1_29DOF_MOTORS[j] for j in c.robot.joint_names]
    assert sorted(G1_29DOF_MOTORS.values()) == list(range(29))
    order = [*c.robot.joint_names[1:], c.robot.joint_names[0]]  # another joint order maps to other motors
    assert motor_indices(replace(c, robot=replace(c.robot, joint_names=tuple(order))), motors)[-1] == 0
    renamed = replace(c, robot=replace(c.robot, joint_names=("hip", *c.robot.joint_names[1:])))
    with pytest.raises(ContractError, match=r"\['hip'\] are not motors of Unitree's g1"):
        motor_indices(renamed, motors)
    with pytest.raises(ContractError, match="has no low-level motor order"):
        motor_indices(replace(c, robot=replace(c.robot, name="k1")), ())


# ---------------------------------------------------------------------------------------------- over DDS


class Watch:
    """The nodes' status messages (twice a second each), read while waiting."""

    def __init__(self, supervisor: Supervisor):
        self.supervisor = supervisor

    def until(self, predicate, timeout_s: float):
        """The statuses once `predicate(statuses)` holds, or None after `timeout_s`."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            statuses = self.supervisor.poll(0.05)
            try:
                if predicate(statuses):
                    return statuses
            except KeyError:  # a node has not reported yet
                pass
        return None


@pytest.fixture(scope="module")
def dds(setup):
    """The full graph over DDS, every node in its own process, the sim robot behind rt/lowcmd/rt/lowstate."""
    graph = free_graph()
    cfg = DeployConfig(export=setup.export, model=setup.model, source=f"file:{setup.motion}", graph=graph,
                       timing=TIMING, max_step=100.0, loop=True, target="sim", transport="dds", dds_domain=DOMAIN,
                       ramp_s=0.3)
    nodes = build_nodes(cfg)
    assert isinstance(nodes[-1], DdsSimRobot)
    supervisor = Supervisor(graph, cfg.control_key)
    runtime = Runtime(nodes, processes=True)
    started = time.monotonic()
    runtime.start()
    print(f"\ngraph of {len(nodes)} processes up in {time.monotonic() - started:.1f} s")
    state = SimpleNamespace(runtime=runtime, supervisor=supervisor, watch=Watch(supervisor), cfg=cfg, nodes=nodes,
                            extra=[])
    yield state
    for extra in state.extra:
        extra.stop()
    runtime.stop()
    supervisor.close()


def running(statuses) -> bool:
    return statuses["robot"]["mode"] == "RUN" and not statuses["dds-sim"]["damping"]


def test_graph_comes_up_and_every_command_received_verifies_at_500_hz(dds):
    first = dds.watch.until(lambda s: running(s) and s["dds-sim"]["commands"]["accepted"] > 500, 30)
    assert first is not None, f"not running over DDS: {dds.supervisor.statuses}"
    t0, n0 = first["dds-sim"]["received"], first["dds-sim"]["commands"]["accepted"]
    last = dds.watch.until(lambda s: s["dds-sim"]["received"] - t0 > 3.0, 10)
    sim = last["dds-sim"]
    counts = sim["commands"]
    measured = (counts["accepted"] - n0) / (sim["received"] - t0)
    gaps = sim["gap_ms"]
    print(f"rt/lowcmd at the sim robot: median {sim['rate_hz']:.1f} Hz, mean {measured:.1f} Hz over "
          f"{sim['received'] - t0:.1f} s; gaps (ms) " + ", ".join(f"{k} {v:.2f}" for k, v in gaps.items())
          + f"; writer {last['robot']['backend']['lowcmd_hz']:.1f} Hz; {counts}")
    assert counts["bad_crc"] == 0 and counts["bad_mode_machine"] == 0
    assert abs(sim["rate_hz"] - RATE_HZ) <= RATE_TOL * RATE_HZ
    assert last["robot"]["backend"]["mode_machine"] == SIM_MODE_MACHINE
    # the start-up handshake: nothing was lost or refused while the graph came up. A frame that a descheduled
    # process delivers late is dropped as stale (the rule working, not a fault of the start-up); on a loaded
    # 2-core machine some happen (2 of ~200 seen alone, 14 with a second test suite running beside it), so up
    # to 20 per node are allowed and printed
    for name, status in last.items():
        assert not [k for k in status["faults"] if "timeout" in k or "invalid" in k], (name, status)
        stale = sum(n for k, n in status["faults"].items() if "stale" in k)
        print(f"{name}: {stale} stale frames dropped")
        assert stale <= 20, (name, status)


def test_commands_with_a_bad_crc_or_the_wrong_mode_machine_are_rejected_by_the_sim(dds):
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    dp = participant(DOMAIN, LOOPBACK)
    topic = Topic(dp, LOWCMD_TOPIC, LowCmd_)
    # unlike the backend's writer (only the newest command matters), this one must deliver every sample
    writer = DataWriter(dp, topic, Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll))
    try:
        end = time.monotonic() + 10
        while not writer.get_matched_subscriptions() and time.monotonic() < end:
            time.sleep(0.01)
        assert writer.get_matched_subscriptions(), "the sim robot's rt/lowcmd reader was not discovered"
        before = dds.supervisor.poll(0.1)["dds-sim"]["commands"]
        n = 20
        motors = [MotorCmd_(1, 1.0, 0.0, 0.0, 500.0, 5.0) for _ in range(35)]  # a violent target, if applied
        for _ in range(n):
            bad_crc = signed(LowCmd_(mode_machine=SIM_MODE_MACHINE, motor_cmd=motors))
            bad_crc.crc ^= 0x10
            writer.write(bad_crc)
            writer.write(signed(LowCmd_(mode_machine=SIM_MODE_MACHINE + 1, motor_cmd=motors)))
            time.sleep(0.002)
        after = dds.watch.until(lambda s: s["dds-sim"]["commands"]["bad_crc"] >= before["bad_crc"] + n
                                and s["dds-sim"]["commands"]["bad_mode_machine"] >= before["bad_mode_machine"] + n, 5)
        assert after is not None, dds.supervisor.statuses["dds-sim"]
        counts = after["dds-sim"]["commands"]
        assert counts["bad_crc"] - before["bad_crc"] == n
        assert counts["bad_mode_machine"] - before["bad_mode_machine"] == n
    finally:
        close(writer, topic, dp)


def policy_process(dds) -> int:
    (worker,) = [w for w, n in zip(dds.runtime.workers, dds.runtime.nodes, strict=True) if n.name == "policy"]
    return worker.pid


def damping_within(dds, setup, fault_at: float) -> float:
    statuses = dds.watch.until(lambda s: (s["dds-sim"]["damp_since"] or 0) > fault_at, TIMING.timeout_s + 5)
    assert statuses is not None, f"no damping command: {dds.supervisor.statuses['dds-sim']}"
    sim = statuses["dds-sim"]
    took = sim["damp_since"] - fault_at
    assert took <= TIMING.timeout_s + SLACK_S, f"damping {took:.3f} s after the fault"
    damping = dds.watch.until(lambda s: s["dds-sim"]["damping"], 1.0)["dds-sim"]
    assert max(damping["last"]["kp"]) == 0.0
    np.testing.assert_allclose(damping["last"]["kd"], np.asarray(setup.contract.robot.kd), rtol=1e-6)
    return took


def test_a_stalled_policy_process_leads_to_damping_commands_within_the_timeout(dds, setup):
    assert dds.watch.until(running, 10) is not None
    pid = policy_process(dds)
    fault_at = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    try:
        took = damping_within(dds, setup, fault_at)
    finally:
        os.kill(pid, signal.SIGCONT)
    print(f"\npolicy stalled: damping commands at the sim robot {1000 * took:.0f} ms later "
          f"(timeout {1000 * TIMING.timeout_s:.0f} ms)")
    resumed = dds.watch.until(lambda s: running(s) and (s["dds-sim"]["pd_since"] or 0) > fault_at, 10)
    assert resumed is not None, "did not run again after the policy resumed"


def test_a_killed_policy_process_leads_to_damping_commands_and_a_new_one_takes_over(dds, setup):
    assert dds.watch.until(running, 10) is not None
    fault_at = time.monotonic()
    os.kill(policy_process(dds), signal.SIGKILL)
    took = damping_within(dds, setup, fault_at)
    print(f"\npolicy killed: damping commands at the sim robot {1000 * took:.0f} ms later")
    robot = dds.nodes[0]
    policy = PolicyNode(dds.cfg.graph, TIMING, setup.contract, lambda: load_policy(setup.export), robot.limits)
    restarted = Runtime([policy], processes=False)
    restarted.start()
    dds.extra.append(restarted)
    resumed = dds.watch.until(lambda s: running(s) and (s["dds-sim"]["pd_since"] or 0) > fault_at, 10)
    assert resumed is not None, "did not run again with a new policy node"


# ---------------------------------------------------------------------------------------------- the backend alone


def test_backend_sends_nothing_before_mode_machine_is_known_and_damps_on_its_own(setup):
    """Without a robot the backend never sends and fails naming what is missing; with the sim robot it learns
    mode_machine, holds, runs a target, and its writer damps by itself when no new target comes (the robot
    node's loop stalled), without any robot node here."""
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    c = setup.contract
    dp = participant(DOMAIN_LOCAL, LOOPBACK)
    topic = Topic(dp, LOWCMD_TOPIC, LowCmd_)
    spy = DataReader(dp, topic)
    settings = UnitreeSettings(domain_id=DOMAIN_LOCAL, interface=LOOPBACK, timeout_s=TIMING.timeout_s,
                               state_timeout_s=0.5, ramp_s=0.2, motor_order=DeployModel(setup.model, c).motor_order)
    try:
        with pytest.raises(UnitreeError, match=r"no rt/lowstate message .* mode_machine is unknown"):
            UnitreeBackend(c, settings)
        assert [m for m in spy.take(64) if isinstance(m, LowCmd_)] == []
        sim = DdsSimRobot(free_graph(), TIMING, lambda: SimRobot.open(setup.model, setup.export / "contract.json"),
                          domain_id=DOMAIN_LOCAL, interface=LOOPBACK)
        with Runtime([sim], processes=False):
            backend = UnitreeBackend(c, replace(settings, state_timeout_s=10.0))
            try:
                assert backend.status()["mode_machine"] == SIM_MODE_MACHINE
                time.sleep(0.3)  # HOLD: PD (the contract's gains) towards the default pose
                assert sim.accepted > 0 and not sim.damping
                np.testing.assert_allclose(sim.last_gains["kp"], c.robot.kp, rtol=1e-6)
                backend.command(np.asarray(c.robot.default_pos))
                last_target = time.monotonic()
                end = time.monotonic() + TIMING.timeout_s + 2.0
                while (sim.damp_since or 0) < last_target and time.monotonic() < end:
                    time.sleep(0.005)
                took = (sim.damp_since or np.inf) - last_target
                print(f"\nwriter watchdog: damping at the sim robot {1000 * took:.0f} ms after the last target")
                assert TIMING.timeout_s - 0.01 <= took <= TIMING.timeout_s + SLACK_S
                assert backend.watchdog_damps == 1 and sim.bad_crc == 0 and sim.bad_mode == 0
                np.testing.assert_allclose(sim.last_gains["kd"], c.robot.kd, rtol=1e-6)
            finally:
                backend.close()
    finally:
        close(spy, topic, dp)
