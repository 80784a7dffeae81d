"""Sources of robot-space target frames: a motion file played as a stream, a list of goal poses, or a
teleoperation stream from another machine. Whatever the origin, the source node sends FRAME messages: root
position, root quaternion (w, x, y, z), joint positions in the contract's order, and their velocities (root
velocities in the world frame), which the encoder turns into z.

Motion and goal files are the files training reads, read by `ufo_core.deploy.motion_file`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ufo_core import rotations
from ufo_core.deploy.link import Publisher, Subscriber
from ufo_core.deploy.node import Graph, Node, Timing
from ufo_core.deploy.observation import quat_multiply
from ufo_core.deploy.wire import Message, MsgType
from ufo_core.errors import UfoError
from ufo_core.motion.smoothing import smooth


class SourceError(UfoError):
    """A `--source` argument that names no kind of source (a file's own problems are `MotionDataError`s)."""


@dataclass(frozen=True)
class Frames:
    """T robot-space frames with velocities, at `fps`."""

    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray
    root_lin_vel: np.ndarray
    root_ang_vel: np.ndarray
    joint_vel: np.ndarray
    fps: float

    def __len__(self) -> int:
        return len(self.root_pos)

    def row(self, i: int) -> list[np.ndarray]:
        return [self.root_pos[i], self.root_quat[i], self.joint_pos[i], self.root_lin_vel[i], self.root_ang_vel[i],
                self.joint_vel[i]]


def motion_frames(root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, fps: float,
                  hz: float) -> Frames:
    """The clip resampled to `hz` (linear; quaternions normalised-linear along the shorter arc), with the
    velocities training gives its expert and reference states (`ufo_core.motion.velocity`): differentiated at
    the clip's own rate, root velocities smoothed by a Gaussian of σ = 2 source frames, then interpolated."""
    t_src = np.arange(len(root_pos)) / fps
    t = np.arange(0.0, t_src[-1] + 1e-9, 1.0 / hz)
    lerp = lambda x: np.stack([np.interp(t, t_src, x[:, i]) for i in range(x.shape[1])], axis=1)  # noqa: E731
    quat = rotations.make_continuous(root_quat.astype(np.float64))  # one hemisphere: the short way
    if len(t_src) == 1:
        zero = np.zeros_like
        return Frames(root_pos.copy(), quat, joint_pos.copy(), zero(root_pos), zero(root_pos), zero(joint_pos), hz)
    dt = 1.0 / fps
    lin = smooth(np.gradient(root_pos, dt, axis=0))
    ang = smooth(rotations.angular_velocity(quat, dt))
    joint_vel = np.gradient(joint_pos, dt, axis=0)
    quat = lerp(quat)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return Frames(lerp(root_pos), quat, lerp(joint_pos), lerp(lin), lerp(ang), lerp(joint_vel), hz)


def goal_frames(root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, hz: float,
                hold_s: float) -> Frames:
    """Each goal pose held still for `hold_s`: velocities zero (a goal is a state to hold, as in training)."""
    k = max(1, round(hold_s * hz))
    rep = lambda x: np.repeat(x, k, axis=0)  # noqa: E731
    pos, quat, joints = rep(root_pos), rep(root_quat), rep(joint_pos)
    return Frames(pos, quat, joints, np.zeros_like(pos), np.zeros_like(pos), np.zeros_like(joints), hz)


class SourceNode(Node):
    """Plays `frames` at their rate (then holds the last one, or loops), or relays a teleoperation stream
    from `teleop` (FRAME messages of the wire format: root_pos, root_quat, joint_pos, optionally the three
    velocities, which are otherwise differentiated here)."""

    name = "source"

    def __init__(self, graph: Graph, timing: Timing, *, frames: Frames | None = None, teleop: str | None = None,
                 n_joints: int = 0, loop: bool = False):
        super().__init__(graph, timing)
        if (frames is None) == (teleop is None):
            raise ValueError("a source plays frames or relays a teleop stream")
        self.frames, self.teleop, self.n, self.loop = frames, teleop, n_joints, loop
        self.index = 0

    def setup(self) -> None:
        self.out = Publisher(self.graph.frames)
        self.inputs: list[Subscriber] = []
        if self.teleop is not None:
            self.stream = Subscriber("source ← teleop", self.teleop, MsgType.FRAME, self.faults,
                                     timeout_s=self.timing.timeout_s)
            self.inputs.append(self.stream)
            self.previous: tuple[float, list[np.ndarray]] | None = None
        elif self.timing.lockstep:
            self.clock = Subscriber("source ← state", self.graph.state, MsgType.STATE, self.faults,
                                    timeout_s=float("inf"))
            self.inputs.append(self.clock)

    def outputs(self) -> list[tuple[str, Publisher, str]]:
        return [("frame", self.out, "encoder")]

    def begin(self) -> None:
        self.deadline = time.monotonic()

    def teardown(self) -> None:
        self.out.close()
        for sub in self.inputs:
            sub.close()

    def step(self) -> None:
        if self.teleop is not None:
            for msg in self.stream.poll(0.005):
                self._relay(msg)
        elif self.timing.lockstep:
            for msg in self.clock.poll(0.005):
                if len(msg.arrays) == 6:
                    self._emit(int(msg.arrays[5][1]))
        else:
            self.deadline += 1.0 / self.frames.fps
            pause = self.deadline - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            self._emit(self.index)
            self.index += 1

    def _emit(self, step: int) -> None:
        i = step % len(self.frames) if self.loop else min(step, len(self.frames) - 1)
        start = time.monotonic()
        self.out.send(MsgType.FRAME, self.frames.row(i), ref=step)
        self.record_processing(time.monotonic() - start)

    def _relay(self, msg: Message) -> None:
        widths = [3, 4, self.n, 3, 3, self.n]
        arrays = list(msg.arrays)
        if len(arrays) not in (3, 6) or [a.size for a in arrays] != widths[: len(arrays)] \
                or not all(np.isfinite(a).all() for a in arrays) or not 0.5 < np.linalg.norm(arrays[1]) < 2.0:
            self.faults.add("source: invalid teleop frame", f"arrays {[a.size for a in arrays]}")
            return
        arrays[1] = arrays[1] / np.linalg.norm(arrays[1])
        if len(arrays) == 3:
            arrays += self._velocities(msg.stamp, arrays)
        self.previous = (msg.stamp, arrays[:3])
        self.out.send(MsgType.FRAME, arrays, ref=msg.seq)
        self.record_processing(time.monotonic() - msg.extra["arrival"])

    def _velocities(self, stamp: float, arrays: list[np.ndarray]) -> list[np.ndarray]:
        """Backward differences from the previous teleop frame (zero for the first, or after a gap)."""
        if self.previous is None or not 0 < stamp - self.previous[0] < self.timing.timeout_s:
            return [np.zeros(3), np.zeros(3), np.zeros(self.n)]
        dt = stamp - self.previous[0]
        (p0, q0, j0), (p1, q1, j1) = self.previous[1], arrays[:3]
        dq = quat_multiply(q1, q0 * [1, -1, -1, -1])
        dq = dq if dq[0] >= 0 else -dq
        angle = 2.0 * np.arctan2(np.linalg.norm(dq[1:]), dq[0])
        axis = dq[1:] / max(np.linalg.norm(dq[1:]), 1e-12)
        return [(p1 - p0) / dt, axis * angle / dt, (j1 - j0) / dt]

    def status(self) -> dict:
        meter = self.inputs[0].meter if self.inputs else None
        return {"rate_hz": meter.rate() if meter else self.frames.fps, "frame": self.index}
