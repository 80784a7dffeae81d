"""Physical plausibility of a clip on its robot, by kinematics alone: joints inside their limits, feet on the
ground (the lowest point of the feet's collision geometry, by forward kinematics), planted feet that do not
slide (foot skating) and no body part inside another (MuJoCo's contacts between the robot's own geoms).

Foot skating (`skating`). A foot is in stance from frame t to t+1 when the lowest point of its collision
geometry is at most CONTACT_HEIGHT (5 mm) above the ground at both frames (any depth below counts: a foot in
the ground touches it) and that point moves vertically slower than CONTACT_CLIMB (0.1 m/s). Only runs of such
intervals lasting MIN_STANCE (0.1 s) or longer are stance phases: a swing foot that passes low over the ground
does so for a frame or two. The first and last TRANSITION (1/30 s) of a phase are touch-down and lift-off,
where at 30 fps the foot lands or leaves between two frames, and are not counted. Skating is the horizontal
speed, over the counted stance intervals of both feet, of the foot's contact point taken as a point of the foot
(`foot_contacts`: rolling over heel or toe is not sliding); the clip fails when its 95th percentile exceeds
`Thresholds.max_skating_m_s`.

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
from ufo_core.motion.kinematics import clip_qpos, foot_geoms, forward_kinematics, lowest_local_points
from ufo_core.robot.model import RobotModel

FEET = ("left_foot", "right_foot")


@dataclass(frozen=True)
class Thresholds:
    """Limits a clip must meet. Defaults are for kinematic clips made by ufo (retargeted or synthesised).

    `max_limit_violation_rad`: how far any joint may be outside its range (IK output sits exactly on a bound
    when a limit binds, so only numerical noise is allowed). `min_foot_z_m`: the feet may sink this far into
    the ground. `max_median_foot_z_m`: the median over frames of the lower foot's lowest point may be this high;
    above it the clip floats (feet on the ground in stance pull the median to ≈ 0 even for runs and jumps).
    `max_self_penetration_m`: the deepest contact between two of the robot's own geoms. Collision meshes of
    adjacent links (an arm hanging against the hip) already touch by a few millimetres in recorded data, so
    zero is not a useful bound. `max_skating_m_s`: the 95th percentile of planted feet's sliding speed (module
    docstring). A planted foot should not move at all; the bound sits above what the LAFAN1 G1 clips show on
    G1 (Unitree's retargets of motion capture: median 0.20 m/s over the 40 clips, 38 of them ≤ 0.30 m/s; their
    planted feet carry a few cm/s of capture noise) and well under the speeds of swing feet
    passing within a centimetre of the ground (1–2.7 m/s in the walks) and of a retargeter that drags a swing
    foot along it (1.8 m/s on 10 s of walking on K1, `ufo_core.motion.retarget`).
    """

    max_limit_violation_rad: float = 1e-3
    min_foot_z_m: float = -0.005
    max_median_foot_z_m: float = 0.03
    max_self_penetration_m: float = 0.02
    max_skating_m_s: float = 0.3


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
    stance_pct: float  # of foot-frame intervals counted as stance (both feet)
    skating_mean_m_s: float  # horizontal speed of planted feet, mean over the counted stance intervals
    skating_p95_m_s: float  # … and its 95th percentile, the one the threshold applies to
    slide_max_m: float  # the longest distance one foot slides in one stance phase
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
#: Stance (module docstring): the contact point at most CONTACT_HEIGHT (m) above the ground and slower than
#: CONTACT_CLIMB (m/s) vertically, for MIN_STANCE (s) or longer; TRANSITION (s) at each end is not counted.
CONTACT_HEIGHT, CONTACT_CLIMB, MIN_STANCE, TRANSITION = 0.005, 0.1, 0.1, 1.0 / 30.0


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
    skate = skating(foot_contacts(robot, clip), clip.fps)
    result = dict(frames=clip.num_frames, limit_violation_pct=float(outside.mean() * 100.0),
                  limit_violation_max_rad=float(max(0.0, excess.max())),
                  worst_joint=robot.spec.joint_names[worst] if per_joint[worst] > 0 else None,
                  foot_z_min_m=float(lowest.min()), foot_z_median_m=float(np.median(lowest)),
                  self_penetration_max_m=float(depth.max()),
                  self_penetration_frames_pct=float((depth > _COUNTED_DEPTH).mean() * 100.0),
                  worst_geom_pair=pair, stance_pct=skate.stance_pct, skating_mean_m_s=skate.mean_m_s,
                  skating_p95_m_s=skate.p95_m_s, slide_max_m=skate.slide_max_m)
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
    if skate.p95_m_s > limits.max_skating_m_s:
        failures.append(f"planted feet slide: 95th percentile {skate.p95_m_s:.3f} m/s over stance frames (allowed "
                        f"{limits.max_skating_m_s}; longest slide {skate.slide_max_m:.3f} m in one stance)")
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


@dataclass(frozen=True)
class FootContacts:
    """Where each foot touches the ground, by forward kinematics; columns are the (left, right) feet.

    `height` (T, 2): the lowest point of the foot's collision geometry (m; the ground is z = 0).
    `velocity` (T−1, 2, 3): the velocity (m/s) of that point, as a point of the foot, from frame t to t+1: the
    point of the sole lowest at frame t is followed to frame t+1 with the foot's motion. A foot that rolls over
    its heel or toe does not move its contact point, so heel strike and toe-off read as no slip where the ankle
    itself moves by centimetres."""

    height: np.ndarray
    velocity: np.ndarray

    @property
    def slip(self) -> np.ndarray:
        """(T−1, 2) horizontal speed (m/s) of each foot's contact point."""
        return np.linalg.norm(self.velocity[..., :2], axis=-1)

    @property
    def climb(self) -> np.ndarray:
        """(T−1, 2) vertical speed (m/s, up > 0) of each foot's contact point."""
        return self.velocity[..., 2]


def foot_contacts(robot: RobotModel, clip: MotionClip) -> FootContacts:
    """Lowest sole point of each foot per frame and its velocity between frames."""
    m = robot.model
    d = mujoco.MjData(m)
    geoms = [foot_geoms(robot, role) for role in FEET]
    for role, g in zip(FEET, geoms, strict=True):
        if not len(g):
            raise ValueError(f"robot '{robot.spec.name}': the {role} key body has no collision geom, so its "
                             "ground contact cannot be measured; give the foot a collider (key_bodies, MJCF)")
    every = np.concatenate(geoms)
    pos = np.empty((clip.num_frames, len(every), 3))
    mat = np.empty((clip.num_frames, len(every), 3, 3))
    for t, qpos in enumerate(clip_qpos(robot, clip)):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        pos[t] = d.geom_xpos[every]
        mat[t] = d.geom_xmat[every].reshape(-1, 3, 3)
    height, velocity = [], []
    start = 0
    frames = np.arange(clip.num_frames)
    for g in geoms:
        xpos, xmat = pos[:, start:start + len(g)], mat[:, start:start + len(g)]
        start += len(g)
        local = lowest_local_points(m, g, xmat)  # (T, G, 3) in each geom's frame
        world = xpos + np.einsum("tgij,tgj->tgi", xmat, local)
        k = np.argmin(np.where(np.isnan(world[..., 2]), np.inf, world[..., 2]), axis=1)
        now = world[frames, k]
        # the same material point one frame later
        later = xpos[frames[1:], k[:-1]] + np.einsum("tij,tj->ti", xmat[frames[1:], k[:-1]], local[frames[:-1], k[:-1]])
        height.append(now[:, 2])
        velocity.append((later - now[:-1]) * clip.fps)
    return FootContacts(height=np.stack(height, axis=1), velocity=np.stack(velocity, axis=1))


@dataclass(frozen=True)
class Skating:
    """Foot skating of a clip (module docstring): `stance` (T−1, 2) the counted stance intervals of each foot,
    `speed` the feet's horizontal contact-point speeds (m/s) over them (both feet), their mean and 95th
    percentile (0 without stance), the share of foot-intervals counted (%) and the longest slide (m) of one foot
    in one stance phase."""

    stance: np.ndarray
    speed: np.ndarray
    mean_m_s: float
    p95_m_s: float
    stance_pct: float
    slide_max_m: float


def stance_intervals(contacts: FootContacts, fps: float) -> np.ndarray:
    """(T−1, 2): the frame intervals t → t+1 in which each foot is planted and counted (module docstring)."""
    low = np.maximum(contacts.height[:-1], contacts.height[1:]) <= CONTACT_HEIGHT
    touching = low & (np.abs(contacts.climb) <= CONTACT_CLIMB)
    shortest = max(3, round(MIN_STANCE * fps))
    trim = max(1, round(TRANSITION * fps))
    out = np.zeros_like(touching)
    for foot in range(touching.shape[1]):
        for start, end in true_runs(touching[:, foot]):
            if end - start >= shortest:
                out[start + trim:end - trim, foot] = True
    return out


def skating(contacts: FootContacts, fps: float) -> Skating:
    """Sliding of planted feet (module docstring) from `foot_contacts`."""
    stance = stance_intervals(contacts, fps)
    slip = contacts.slip
    speed = slip[stance]
    slides = [float(slip[a:b, foot].sum() / fps)
              for foot in range(stance.shape[1]) for a, b in true_runs(stance[:, foot])]
    return Skating(stance=stance, speed=speed, mean_m_s=float(speed.mean()) if speed.size else 0.0,
                   p95_m_s=float(np.percentile(speed, 95)) if speed.size else 0.0,
                   stance_pct=float(stance.mean() * 100.0) if stance.size else 0.0,
                   slide_max_m=max(slides, default=0.0))


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of every run of True in a 1-D boolean array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
