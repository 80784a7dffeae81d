"""Physical plausibility of a clip on its robot, by kinematics alone: joints inside their limits, feet on the
ground (the lowest point of the feet's collision geometry, by forward kinematics) and no body part inside
another (MuJoCo's contacts between the robot's own geoms).

Validation on import (`ufo_core.motion.validate`) only measures joint-limit violations, because recorded and
third-party data often grazes limits and the simulator clamps anyway. Clips that ufo makes itself (the
retargeter's output) can be held to stated thresholds instead, and `ufo data check` applies the same checks
to any file, so a user can see why a clip would make a poor imitation target.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import clip_qpos, forward_kinematics
from ufo_core.robot.model import RobotModel


@dataclass(frozen=True)
class Thresholds:
    """Limits a clip must meet. Defaults are for kinematic clips made by ufo (retargeted or synthesised).

    `max_limit_violation_rad`: how far any joint may be outside its range (IK output sits exactly on a bound
    when a limit binds, so only numerical noise is allowed). `min_foot_z_m`: the feet may sink this far into
    the ground. `max_median_foot_z_m`: the median over frames of the lower foot's lowest point may be this high;
    above it the clip floats (feet on the ground in stance pull the median to ≈ 0 even for runs and jumps).
    `max_self_penetration_m`: the deepest contact between two of the robot's own geoms. Collision meshes of
    adjacent links (an arm hanging against the hip) already touch by a few millimetres in recorded data, so
    zero is not a useful bound.
    """

    max_limit_violation_rad: float = 1e-3
    min_foot_z_m: float = -0.005
    max_median_foot_z_m: float = 0.03
    max_self_penetration_m: float = 0.02


@dataclass(frozen=True)
class Plausibility:
    """What `measure` found on a clip, and whether it meets the thresholds (`failures` is empty then)."""

    frames: int
    limit_violation_pct: float  # of joint samples outside their range
    limit_violation_max_rad: float
    worst_joint: str | None
    foot_z_min_m: float
    foot_z_median_m: float
    self_penetration_max_m: float
    self_penetration_frames_pct: float  # frames with any self-contact deeper than 1 mm
    worst_geom_pair: str | None
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        out = asdict(self)
        out["failures"] = list(self.failures)
        return out


#: Self-contacts shallower than this are reported in the depth but not counted as penetrating frames.
_COUNTED_DEPTH = 1e-3


def measure(clip: MotionClip, robot: RobotModel, thresholds: Thresholds | None = None) -> Plausibility:
    """Measure joint limits, foot height and self-penetration on every frame of `clip` and compare them with
    `thresholds` (the defaults when None)."""
    limits = thresholds or Thresholds()
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    excess = np.maximum(lo - clip.joint_pos, clip.joint_pos - hi)
    outside = excess > 1e-6
    per_joint = outside.mean(axis=0)
    worst = int(np.argmax(np.max(excess, axis=0)))
    lowest = forward_kinematics(robot, clip).lowest_foot_z
    depth, pair = self_penetration(robot, clip)
    result = dict(frames=clip.num_frames, limit_violation_pct=float(outside.mean() * 100.0),
                  limit_violation_max_rad=float(max(0.0, excess.max())),
                  worst_joint=robot.spec.joint_names[worst] if per_joint[worst] > 0 else None,
                  foot_z_min_m=float(lowest.min()), foot_z_median_m=float(np.median(lowest)),
                  self_penetration_max_m=float(depth.max()),
                  self_penetration_frames_pct=float((depth > _COUNTED_DEPTH).mean() * 100.0),
                  worst_geom_pair=pair)
    failures = []
    if result["limit_violation_max_rad"] > limits.max_limit_violation_rad:
        failures.append(f"joint '{result['worst_joint']}' exceeds its limits by "
                        f"{result['limit_violation_max_rad']:.4f} rad (allowed {limits.max_limit_violation_rad})")
    if result["foot_z_min_m"] < limits.min_foot_z_m:
        failures.append(f"a foot sinks {-result['foot_z_min_m']:.4f} m into the ground (allowed "
                        f"{-limits.min_foot_z_m})")
    if result["foot_z_median_m"] > limits.max_median_foot_z_m:
        failures.append(f"the feet float: median lowest foot point {result['foot_z_median_m']:.4f} m (allowed "
                        f"{limits.max_median_foot_z_m})")
    if result["self_penetration_max_m"] > limits.max_self_penetration_m:
        failures.append(f"self-penetration {result['self_penetration_max_m']:.4f} m between {pair} (allowed "
                        f"{limits.max_self_penetration_m})")
    return Plausibility(**result, failures=tuple(failures))


def self_penetration(robot: RobotModel, clip: MotionClip) -> tuple[np.ndarray, str | None]:
    """(T,) deepest penetration (m, ≥ 0) between two of the robot's own geoms per frame, from MuJoCo's
    collision detection (the model's own contype/conaffinity and parent-child exclusions apply), and the
    'geom/body — geom/body' names of the deepest pair over the clip (None without any self-contact)."""
    m = robot.model
    d = mujoco.MjData(m)
    depth = np.zeros(clip.num_frames)
    worst, worst_depth = None, 0.0
    for t, qpos in enumerate(clip_qpos(robot, clip)):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for c in d.contact[:d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if b1 == 0 or b2 == 0 or c.dist >= 0.0:
                continue
            if -c.dist > depth[t]:
                depth[t] = -c.dist
            if -c.dist > worst_depth:
                worst_depth, worst = -c.dist, f"{_geom_name(m, c.geom1)} — {_geom_name(m, c.geom2)}"
    return depth, worst


def _geom_name(m: mujoco.MjModel, geom: int) -> str:
    body = m.body(m.geom_bodyid[geom]).name
    return f"{m.geom(geom).name or f'geom {geom}'} ({body})"
