"""The deploy runtime's parts that need no export: the wire format (round trip, corruption, truncation,
another version), the command safety check, and motion files read into frames."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from ufo_core.deploy.contract import RobotContract
from ufo_core.deploy.motion_file import read_frames
from ufo_core.deploy.safety import SafetyLimits, check_command, screen_command
from ufo_core.deploy.source import goal_frames, motion_frames
from ufo_core.deploy.wire import HEADER_SIZE, WIRE_VERSION, MsgType, WireError, decode, encode
from ufo_core.errors import MotionDataError


def test_round_trip_of_arrays_and_text():
    data = encode(MsgType.STATE, 7, 12.5, [np.arange(3.0), np.array([0.5])], text={"a": 1}, ref=6, epoch=99)
    msg = decode(data)
    assert (msg.type, msg.seq, msg.stamp, msg.ref, msg.epoch, msg.text) == (MsgType.STATE, 7, 12.5, 6, 99, {"a": 1})
    np.testing.assert_array_equal(msg.arrays[0], [0.0, 1.0, 2.0])
    assert msg.arrays[1].dtype == np.float64 and msg.arrays[1][0] == 0.5


@pytest.mark.parametrize("damage", ["flip", "truncate", "magic", "version", "type", "empty"])
def test_damaged_messages_do_not_decode(damage):
    data = bytearray(encode(MsgType.COMMAND, 1, 0.0, [np.ones(29)]))
    if damage == "flip":
        data[HEADER_SIZE + 10] ^= 0x01
    elif damage == "truncate":
        data = data[:-4]
    elif damage == "magic":
        data[0:4] = b"XXXX"
    elif damage == "version":
        data[4] = WIRE_VERSION + 1
    elif damage == "type":
        data[5] = 99
    else:
        data = data[:10]
    with pytest.raises(WireError):
        decode(bytes(data))


def test_header_layout_is_the_documented_one():
    data = encode(MsgType.FRAME, 3, 1.0, [], ref=2, epoch=5)
    assert HEADER_SIZE == 44 and data[:4] == b"UFOW"
    assert struct.unpack_from("<BBHIQQd", data, 4) == (WIRE_VERSION, 1, 0, 5, 3, 2, 1.0)


CONTRACT = SimpleNamespace(action=SimpleNamespace(clip=1.0, scale=(0.5, 0.5)),
                           robot=SimpleNamespace(default_pos=(0.0, 0.0), joint_names=("a", "b")))


def test_safety_check_refuses_what_must_not_be_sent():
    limits = SafetyLimits.for_contract(CONTRACT, np.array([[-1.0, 1.0], [-0.2, 0.2]]), max_step=0.3)
    np.testing.assert_allclose(limits.upper, [1.0 + 1e-6, 0.5 + 1e-6])  # the joint range or the action's reach
    assert check_command(np.array([0.9, 0.4]), limits, None) is None
    assert "non-finite" in check_command(np.array([np.nan, 0.0]), limits, None)
    assert "outside" in check_command(np.array([0.0, 0.6]), limits, None)
    assert "jumps" in check_command(np.array([0.5, 0.0]), limits, np.array([0.1, 0.0]))
    assert "targets for" in check_command(np.zeros(3), limits, None)
    # accepted targets are clamped to the joint range ± the margin (default 0) before the rate limit
    clamped, reason = screen_command(np.array([0.0, 0.4]), limits, None)
    assert reason is None and clamped.tolist() == [0.0, 0.2]
    wide = SafetyLimits.for_contract(CONTRACT, np.array([[-1.0, 1.0], [-0.2, 0.2]]), max_step=0.3, margin=0.1)
    assert screen_command(np.array([0.0, 0.4]), wide, None)[0].tolist() == [0.0, pytest.approx(0.3)]
    free = SafetyLimits.for_contract(CONTRACT, np.array([[-1.0, 1.0], [-0.2, 0.2]]), max_step=0.3, clamp=False)
    assert screen_command(np.array([0.0, 0.4]), free, None)[0].tolist() == [0.0, 0.4]
    assert "jumps" in check_command(np.array([0.0, 0.4]), limits, np.array([0.0, -0.2]))  # clamped 0.2: 0.4 rad


def test_motion_files_csv_and_npz(tmp_path):
    toy = RobotContract(name="toy", joint_names=("a", "b"), kp=(1.0, 1.0), kd=(0.1, 0.1), default_pos=(0.0, 0.0),
                        effort_limit=(1.0, 1.0))
    contract = SimpleNamespace(robot=toy)  # the reader needs the contract's robot only
    t = np.arange(11) / 10.0
    rows = np.column_stack([t, 0 * t, 0 * t + 1, np.cos(t / 2), 0 * t, 0 * t, np.sin(t / 2), 2 * t, -t])
    csv = tmp_path / "m.csv"  # training's CSV header; named columns may come in any order
    np.savetxt(csv, rows, delimiter=",", comments="",
               header="root_pos_x,root_pos_y,root_pos_z,root_quat_w,root_quat_x,root_quat_y,root_quat_z,b,a")
    root_pos, root_quat, joint_pos, fps = read_frames(csv, contract, fps=10.0)
    np.testing.assert_allclose(joint_pos[:, 0], -t)  # reordered to the contract's joints
    frames = motion_frames(root_pos, root_quat, joint_pos, fps, 50.0)
    assert len(frames) == 51
    np.testing.assert_allclose(frames.root_lin_vel[5:-5, 0], 1.0, atol=1e-6)
    np.testing.assert_allclose(frames.root_ang_vel[5:-5], [[0, 0, 1.0]] * 41, atol=2e-3)  # yaw rate 1 rad/s
    goals = goal_frames(root_pos[:2], root_quat[:2], joint_pos[:2], 50.0, 0.1)
    assert len(goals) == 10 and not goals.joint_vel.any()
    npz = tmp_path / "m.npz"
    np.savez(npz, root_pos=root_pos, root_quat=root_quat[:, [1, 2, 3, 0]], dof_pos=joint_pos[:, :1])
    with pytest.raises(MotionDataError, match="has 1 joint columns but robot 'toy' has 2"):
        read_frames(npz, contract, fps=10.0)
