"""Motion clip data: what readers return (`RawMotion`) and what the rest of ufo uses (`MotionClip`).

A clip is one motion of a source: a file, or one entry of a multi-motion pickle. Training windows (10 s) are
cut from clips later, when resets and expert batches draw them (`ufo_core.motion.windows`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ufo_core import rotations


class RobotJoints(Protocol):
    """What reading and validating a clip needs of a robot. A RobotSpec is one; so is the deploy contract's
    robot, so that `ufo deploy` reads and checks motion files with the training code on a robot's computer,
    where the spec's pydantic model is not installed."""

    @property
    def name(self) -> str: ...

    @property
    def joint_names(self) -> Sequence[str]: ...

    @property
    def num_joints(self) -> int: ...

    def canonical_joint_name(self, name: str) -> str | None: ...


@dataclass
class RawMotion:
    """Arrays as a reader found them, before validation.

    `fps` is the frame rate the file itself states (an fps field; a time column goes in `time`), None when it
    states none. `given_fps` is the rate the caller gave (`--fps`, a manifest's `fps:`): it is only a fallback
    for files that state none, and validation refuses it when it contradicts the file's own rate, because a
    clip played at the wrong rate is wrong in every velocity without looking wrong.
    `joint_names` is None when the file has no names (columns are then in the robot's control order).
    `rows` holds the 1-based file row of each frame for text formats (None for binary ones); `labels` maps
    each array to per-column labels so validation errors can name the offending column.
    """

    name: str
    path: Path
    root_pos: np.ndarray
    root_quat: np.ndarray  # (T, 4) w, x, y, z
    joint_pos: np.ndarray
    fps: float | None
    joint_names: list[str] | None = None
    given_fps: float | None = None
    time: np.ndarray | None = None
    rows: np.ndarray | None = None
    labels: dict[str, list[str]] = field(default_factory=dict)

    def where(self, array: str, frame: int, column: int) -> tuple[int | None, str]:
        """(row, column label) of an element, for error messages."""
        labels = self.labels.get(array)
        label = labels[column] if labels and column < len(labels) else f"{array}[{column}]"
        if self.rows is None:
            return None, f"{label} at frame {frame}"
        return int(self.rows[frame]), label


@dataclass(frozen=True)
class MotionClip:
    """A validated clip: root pose and joint positions in the robot's control order, at `fps`."""

    name: str
    source: str
    fps: float
    root_pos: np.ndarray  # (T, 3) metres, world frame, z up
    root_quat: np.ndarray  # (T, 4) w, x, y, z, unit, hemisphere-continuous
    joint_pos: np.ndarray  # (T, n) radians / metres
    synthetic: bool = False

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    def joint_vel(self) -> np.ndarray:
        """Central differences at this clip's rate, unsmoothed. Reset states and expert observations use the
        import's velocities instead (`ImportedClip.velocities`: from the source rate, body ones smoothed)."""
        return _gradient(self.joint_pos, self.dt)

    def root_lin_vel(self) -> np.ndarray:
        return _gradient(self.root_pos, self.dt)

    def root_ang_vel(self) -> np.ndarray:
        """World-frame angular velocity of the root."""
        if self.num_frames < 2:
            return np.zeros((self.num_frames, 3))
        return rotations.angular_velocity(self.root_quat, self.dt)


def _gradient(x: np.ndarray, dt: float) -> np.ndarray:
    if x.shape[0] < 2:
        return np.zeros_like(x)
    return np.gradient(x, dt, axis=0)
