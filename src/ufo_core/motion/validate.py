"""Turn a reader's RawMotion into a MotionClip for a robot, or fail with an error naming file, row, column.

Checks: shapes and frame count, joint names against the RobotSpec (aliases allowed, nothing missing or
extra), joint count when the file has no names, finite values, quaternion norms, fps (the file's own, from an fps
field or time stamps, which must strictly increase; a given rate only for files that state none, and refused
when it contradicts the file's), and root height. Joint-limit violations are measured, not refused:
retargeted data often grazes limits and the simulator clamps anyway.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ufo_core import rotations
from ufo_core.errors import MotionDataError, shorten
from ufo_core.motion.clip import MotionClip, RawMotion, RobotJoints

if TYPE_CHECKING:  # the model compiles MuJoCo; deploy uses the checks that need none
    from ufo_core.robot.model import RobotModel

QUAT_NORM_TOLERANCE = 0.05  # text files round quaternions; a wrong column order is off by far more
MIN_FPS, MAX_FPS = 1.0, 1000.0
# A given frame rate within this fraction of the file's own agrees with it (29.97 for 30, time stamps rounded
# to 0.1 ms); common rates (24, 25, 30, 50, 60, 100, 120) are at least 4 % apart.
FPS_TOLERANCE = 0.01
# A root whose highest point in the clip is below this fraction of the standing height, or whose median is
# above this multiple of it, is most likely in other units or of another robot.
ROOT_HEIGHT_MIN_FRACTION, ROOT_HEIGHT_MAX_FACTOR = 0.25, 3.0


@dataclass(frozen=True)
class ClipReport:
    """What validation measured about a clip (kept in the cache and the import report)."""

    frames: int
    fps: float
    seconds: float
    limit_violation_pct: float
    worst_joint: str | None
    worst_joint_pct: float


def conform(raw: RawMotion, robot: RobotModel) -> tuple[MotionClip, ClipReport]:
    spec = robot.spec
    root_pos, root_quat, joint_pos = checked_arrays(raw, spec)
    fps = frame_rate(raw)
    check_root_height(raw, spec.name, spec.standing_height)
    clip = MotionClip(name=raw.name, source=str(raw.path), fps=fps, root_pos=root_pos,
                      root_quat=rotations.make_continuous(root_quat), joint_pos=joint_pos)
    return clip, measure(clip, robot)


def checked_arrays(raw: RawMotion, robot: RobotJoints, *,
                   min_frames: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root_pos, unit root_quat w x y z, joint_pos in the robot's order) of a raw motion, after the checks
    that need no robot model: shapes and frame count, joint names or count, finite values, quaternion norms.
    `ufo deploy` calls it with the contract's robot and `min_frames=1` for goal files (one pose is enough)."""
    path = raw.path
    _check_shapes(raw, min_frames)
    joint_pos = _reorder_joints(raw, robot)
    for key, array in (("root_pos", raw.root_pos), ("root_quat", raw.root_quat), ("joint_pos", raw.joint_pos)):
        bad = np.argwhere(~np.isfinite(array))
        if bad.size:
            frame, col = (int(v) for v in bad[0])
            row, label = raw.where(key, frame, col)
            raise MotionDataError(path, f"value {array[frame, col]} is not finite ({len(bad)} such values)",
                                  row=row, column=label)
    norms = np.linalg.norm(raw.root_quat, axis=1)
    off = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOLERANCE)
    if off.size:
        row, _ = raw.where("root_quat", int(off[0]), 0)
        raise MotionDataError(path, f"root quaternion has norm {norms[off[0]]:.4f} (should be 1) in {off.size} "
                                    "frames; check the column order (x, y, z, w) and units", row=row,
                              column="root quaternion")
    return raw.root_pos.copy(), rotations.normalize(raw.root_quat), joint_pos


def check_root_height(raw: RawMotion, robot_name: str, standing_height: float) -> None:
    """Refuse a root whose height is implausible for the robot: most likely other units, axes or robot."""
    heights = raw.root_pos[:, 2]
    if heights.max() < ROOT_HEIGHT_MIN_FRACTION * standing_height or \
            np.median(heights) > ROOT_HEIGHT_MAX_FACTOR * standing_height:
        raise MotionDataError(raw.path, f"root height (median {np.median(heights):.3f} m, max {heights.max():.3f} m) "
                                        f"is implausible for '{robot_name}' (stands at {standing_height:g} m): "
                                        "wrong units (cm?), axes (y up?) or robot", column="root z")


def _check_shapes(raw: RawMotion, min_frames: int) -> None:
    frames = raw.root_pos.shape[0]
    expected = {"root_pos": (frames, 3), "root_quat": (frames, 4)}
    for key, shape in expected.items():
        if getattr(raw, key).shape != shape:
            raise MotionDataError(raw.path, f"'{key}' has shape {getattr(raw, key).shape}, expected {shape}")
    if raw.joint_pos.ndim != 2 or raw.joint_pos.shape[0] != frames:
        raise MotionDataError(raw.path, f"joint positions have shape {raw.joint_pos.shape}, expected ({frames}, n)")
    if frames < min_frames:
        what = "a clip" if min_frames > 1 else "a pose file"
        raise MotionDataError(raw.path, f"has {frames} frame(s); {what} needs at least {min_frames}")


def _reorder_joints(raw: RawMotion, robot: RobotJoints) -> np.ndarray:
    n_file = raw.joint_pos.shape[1]
    if raw.joint_names is None:
        if n_file != robot.num_joints:
            raise MotionDataError(raw.path, f"has {n_file} joint columns but robot '{robot.name}' has "
                                            f"{robot.num_joints} joints: wrong robot, or name the joints")
        return raw.joint_pos.copy()
    if len(raw.joint_names) != n_file:
        raise MotionDataError(raw.path, f"names {len(raw.joint_names)} joints for {n_file} joint columns",
                              column="joint_names")
    mapped = [robot.canonical_joint_name(n) for n in raw.joint_names]
    unknown = [n for n, m in zip(raw.joint_names, mapped, strict=True) if m is None]
    if unknown:
        raise MotionDataError(raw.path, f"joints {shorten(unknown, 300)} are not joints of robot '{robot.name}' "
                                        "(add joint_aliases to the spec, or pick the right robot)",
                              column=shorten(unknown[0], 60))
    dup = sorted(m for m, n in Counter(mapped).items() if n > 1)  # counted: linear in the file's columns
    if dup:
        raise MotionDataError(raw.path, f"several columns map to the same joint(s) {dup}")
    column_of = {m: i for i, m in enumerate(mapped)}
    missing = [j for j in robot.joint_names if j not in column_of]
    if missing:
        raise MotionDataError(raw.path, f"lacks joints {missing} of robot '{robot.name}'")
    return raw.joint_pos[:, [column_of[j] for j in robot.joint_names]].copy()


def frame_rate(raw: RawMotion) -> float:
    """The clip's frame rate: the file's own (fps field, else time stamps) when it states one, else the rate
    given for it. A given rate that contradicts the file's is refused rather than applied: it would silently
    rescale every velocity, and a rate a file records is the rate it was captured or exported at."""
    given = raw.given_fps
    if given is not None and not (np.isfinite(given) and MIN_FPS <= given <= MAX_FPS):
        raise MotionDataError(raw.path, f"the frame rate given for this file ({given:g}: option --fps, or field "
                                        f"`fps:` of its dataset in the manifest) is outside [{MIN_FPS:g}, "
                                        f"{MAX_FPS:g}]")
    stated = _stated_fps(raw)
    if stated is None:
        if given is None:
            raise MotionDataError(raw.path, "frame rate unknown: the file has no time column or fps field; give it "
                                            "(--fps, or `fps:` for this dataset in the manifest)")
        return float(given)
    fps, origin = stated
    if not (np.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        if origin == "time":
            raise MotionDataError(raw.path, f"time stamps give {fps:g} fps (median step), outside [{MIN_FPS:g}, "
                                            f"{MAX_FPS:g}]: are they in seconds?", column="time")
        raise MotionDataError(raw.path, f"field 'fps' of the file is {fps:g}, outside [{MIN_FPS:g}, {MAX_FPS:g}]")
    if given is not None and abs(given - fps) > FPS_TOLERANCE * fps:
        what = "its time stamps give" if origin == "time" else "its field 'fps' states"
        raise MotionDataError(raw.path, f"{what} {fps:g} fps, but {given:g} fps was given (option --fps, or field "
                                        "`fps:` of its dataset in the manifest). A file's own rate is used when it "
                                        "states one: drop the given rate, or correct the file")
    return float(fps)


def _stated_fps(raw: RawMotion) -> tuple[float, str] | None:
    """(rate, "fps" or "time") the file states: its fps field, else its time stamps; None when it states none."""
    if raw.time is not None:
        dt = np.diff(raw.time)
        bad = np.flatnonzero(~(dt > 0))
        if bad.size:
            row, _ = raw.where("time", int(bad[0]) + 1, 0)
            raise MotionDataError(raw.path, f"time stamps must strictly increase; {raw.time[bad[0] + 1]} follows "
                                            f"{raw.time[bad[0]]}", row=row, column="time")
    if raw.fps is not None:
        return float(raw.fps), "fps"
    if raw.time is not None:
        return 1.0 / float(np.median(dt)), "time"
    return None


def measure(clip: MotionClip, robot: RobotModel) -> ClipReport:
    """Frame count, rate, duration and joint-limit violations of a clip (at its own rate)."""
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    outside = (clip.joint_pos < lo - 1e-6) | (clip.joint_pos > hi + 1e-6)
    per_joint = outside.mean(axis=0) * 100.0
    worst = int(np.argmax(per_joint))
    return ClipReport(frames=clip.num_frames, fps=clip.fps, seconds=clip.duration,
                      limit_violation_pct=float(outside.mean() * 100.0),
                      worst_joint=robot.spec.joint_names[worst] if per_joint[worst] > 0 else None,
                      worst_joint_pct=float(per_joint[worst]))
