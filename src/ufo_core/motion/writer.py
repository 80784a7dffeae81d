"""Write a clip as a CSV with a header, the self-describing form that `ufo_core.motion.readers.csv` reads.

Clips ufo makes (retargeted ones) leave it this way: joints named (so the file can be checked against the
robot without knowing its column order), a `time` column (so the frame rate travels with the file), and the
quaternion in the x, y, z, w order of every CSV ufo reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ufo_core.config import atomic_write_text
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.readers.csv import ROOT_POS
from ufo_core.robot.spec import RobotSpec

ROOT_QUAT_XYZW = ["root_quat_x", "root_quat_y", "root_quat_z", "root_quat_w"]


def write_csv(clip: MotionClip, robot: RobotSpec, path: Path) -> Path:
    """Write `clip` (joints in `robot`'s control order) to `path`, atomically. Values keep 9 significant
    digits (micro-radians, far below what any robot resolves); time stamps keep nanoseconds, so the reader
    recovers the frame rate to a relative 1e-6."""
    if clip.joint_pos.shape[1] != robot.num_joints:
        raise ValueError(f"clip '{clip.name}' has {clip.joint_pos.shape[1]} joints, robot '{robot.name}' has "
                         f"{robot.num_joints}")
    header = ["time", *ROOT_POS, *ROOT_QUAT_XYZW, *robot.joint_names]
    quat_xyzw = clip.root_quat[:, [1, 2, 3, 0]]
    table = np.column_stack([clip.root_pos, quat_xyzw, clip.joint_pos])
    rows = [f"{k / clip.fps:.9f}," + ",".join(f"{v:.9g}" for v in row) for k, row in enumerate(table)]
    atomic_write_text(path, "\n".join([",".join(header), *rows]) + "\n")
    return path
