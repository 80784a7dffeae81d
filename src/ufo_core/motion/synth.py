"""Embedded default motions: kinematic clips synthesised for any robot from its spec's key bodies.

A new robot should have something to imitate before anyone retargets motion capture to it, so ufo makes a
small set of everyday motions (standing, squatting, raising the arms, waving, twisting, stepping in place)
for whatever `RobotSpec` it is given. There are no per-robot joint tables: each clip is a plan of key-body
targets (root, torso, feet, hands) expressed relative to the robot's own default pose and size, and a
damped-least-squares (Levenberg-Marquardt) inverse kinematics on the MuJoCo model turns the plan into joint
positions frame by frame, warm-started from the previous frame. Afterwards the root is moved vertically so
that the lowest point of the stance feet's collision geometry is exactly at z = 0.

The clips start and end in the default pose, so they loop and blend with each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import forward_kinematics, limb_root
from ufo_core.robot.model import RobotModel

#: Names of the synthesised clips, in the order `synthesize_default_motions` returns them.
DEFAULT_MOTION_NAMES: tuple[str, ...] = tuple(
    f"synthetic/{name}" for name in ("stand", "squat", "arm_raise", "wave", "torso_twist", "step_in_place"))

#: How far the squat lowers the root, as a fraction of the standing root height.
SQUAT_DEPTH = 0.13
#: Peak height of a lifted foot in `step_in_place`, as a fraction of the standing root height.
STEP_LIFT = 0.07
#: Fraction of the stance foot's sideways distance from the root by which the root shifts over it.
STEP_SHIFT = 0.8
#: Amplitude of the torso yaw oscillation in `torso_twist` (radians).
TWIST_AMPLITUDE = 0.4
#: Depth of the breathing sway in `stand`, as a fraction of the standing root height.
BREATH_DEPTH = 0.004
#: Frequency of the side-to-side hand motion in `wave` (Hz).
WAVE_FREQUENCY = 1.0

# Weights of the squared task residuals (metres and radians). Feet and root dominate so that the contacts
# hold to well under a millimetre; hands are softer so an unreachable hand target bends, not the legs.
_W_FOOT_POS, _W_FOOT_ROT = 1e5, 1e4
_W_ROOT_POS, _W_ROOT_ROT = 1e5, 1e3
_W_TORSO_ROT, _W_TWIST_ROT = 1e3, 1e4
_W_HAND_POS = 1e3
# Pull of every control joint towards its default position: resolves the redundancy (arms without a hand
# task, waist, wrists) the same way on every frame, which is what keeps the clips smooth.
_W_POSTURE = 0.1
# Levenberg-Marquardt damping: the smallest keeps steps finite near singular poses (straight knees); it grows
# after a rejected step, and once it passes the largest the frame keeps the pose it has.
_DAMPING, _MAX_DAMPING = 0.1, 1e8
_TOLERANCE = 1e-5  # radians (or metres): a step this small ends the frame
_ITERATIONS = 50  # per frame at most; a warm-started frame takes about three
# Each joint moves at most this fraction of its spec velocity limit (G1 legs: 10 rad/s).
_SPEED_FRACTION = 0.5
# While stepping the root also dips by this fraction of its height: the stance knee stays bent, away from
# the straight-leg singularity, when the root moves over the foot.
_STEP_DIP = 0.03


@dataclass(frozen=True)
class _Point:
    """A key body resolved to a model body and a fixed offset in that body's frame (extended bodies)."""

    body: int
    offset: np.ndarray


@dataclass(frozen=True)
class _Target:
    """One IK task for one frame: a world position and/or orientation for a key body."""

    point: _Point
    pos: np.ndarray | None = None
    quat: np.ndarray | None = None
    w_pos: float = 0.0
    w_rot: float = 0.0


@dataclass(frozen=True)
class _Rig:
    """The robot's grounded default pose and the geometry the clip plans are built from."""

    robot: RobotModel
    qpos: np.ndarray  # (nq,) default pose, feet touching z = 0
    points: dict[str, _Point]  # key-body role -> resolved point
    pos: dict[str, np.ndarray]  # role -> world position in the default pose
    quat: dict[str, np.ndarray]  # role -> world orientation in the default pose
    forward: np.ndarray  # horizontal unit vector the robot faces
    left: np.ndarray  # horizontal unit vector from the right foot to the left foot
    up: np.ndarray
    shoulders: dict[str, np.ndarray]  # "left_hand"/"right_hand" -> world position of that arm's first body

    @property
    def root_height(self) -> float:
        return float(self.pos["root"][2])


@dataclass(frozen=True)
class _Plan:
    """Per-frame key-body targets of a clip; a hand row of NaN means "no task for that hand"."""

    root_pos: np.ndarray  # (T, 3)
    torso_quat: np.ndarray  # (T, 4)
    left_foot: np.ndarray  # (T, 3)
    right_foot: np.ndarray  # (T, 3)
    left_hand: np.ndarray  # (T, 3)
    right_hand: np.ndarray  # (T, 3)
    w_torso: float = _W_TORSO_ROT


# ---------------------------------------------------------------------------------------------- public API
def synthesize_default_motions(robot: RobotModel, *, fps: float = 50.0,
                               seconds: float = 4.0) -> list[MotionClip]:
    """All default clips (`DEFAULT_MOTION_NAMES`), each `seconds` long at `fps`."""
    rig = _rig(robot)
    return [_synthesize(rig, name, fps, seconds) for name in DEFAULT_MOTION_NAMES]


def synthesize_motion(robot: RobotModel, name: str, *, fps: float = 50.0, seconds: float = 4.0) -> MotionClip:
    """One default clip by name (with or without the `synthetic/` prefix)."""
    full = name if name.startswith("synthetic/") else f"synthetic/{name}"
    if full not in DEFAULT_MOTION_NAMES:
        raise ValueError(f"unknown synthetic motion '{name}'; known: {list(DEFAULT_MOTION_NAMES)}")
    return _synthesize(_rig(robot), full, fps, seconds)


def _synthesize(rig: _Rig, name: str, fps: float, seconds: float) -> MotionClip:
    if not (fps > 0 and seconds > 0):
        raise ValueError(f"fps and seconds must be positive, got fps={fps}, seconds={seconds}")
    frames = max(2, round(seconds * fps) + 1)
    t = np.arange(frames) / fps
    plan = _PLANS[name.removeprefix("synthetic/")](rig, t, t[-1])
    return _ground(rig.robot, _clip(rig.robot, name, fps, _track(rig, plan, 1.0 / fps)))


# ---------------------------------------------------------------------------------------------- clip plans
def _still(rig: _Rig, frames: int) -> _Plan:
    """The default pose held: every clip plan starts from this and changes what it needs."""
    def tile(v: np.ndarray) -> np.ndarray:
        return np.tile(v, (frames, 1))
    nan = np.full((frames, 3), np.nan)
    return _Plan(root_pos=tile(rig.pos["root"]), torso_quat=tile(rig.quat["torso"]),
                 left_foot=tile(rig.pos["left_foot"]), right_foot=tile(rig.pos["right_foot"]),
                 left_hand=nan, right_hand=nan.copy())


def _plan_stand(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Default pose with a slow breathing dip of the root (a few millimetres, about one per 4 s)."""
    plan = _still(rig, len(t))
    plan.root_pos[:, 2] -= BREATH_DEPTH * rig.root_height * _cycles(t, duration, period=4.0)
    return plan


def _plan_squat(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Root straight down by SQUAT_DEPTH of its height and back up, about one squat per 2 s, feet fixed."""
    plan = _still(rig, len(t))
    plan.root_pos[:, 2] -= SQUAT_DEPTH * rig.root_height * _cycles(t, duration, period=2.0)
    return plan


def _plan_arm_raise(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Both arms swing forward and up until the hands are 60° above horizontal in front of the shoulders,
    hold, and swing back."""
    plan = _still(rig, len(t))
    lift = _plateau(t / duration, 0.35, 0.65)
    for role, out in (("left_hand", plan.left_hand), ("right_hand", plan.right_hand)):
        raise_ = (np.deg2rad(60.0) - _elevation(rig, role)) * lift
        out[:] = _swing_hand(rig, role, rotations.from_axis_angle(raise_[:, None] * -rig.left))
    return plan


def _plan_wave(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """The right arm swings up until the hand is above the shoulder (75° above horizontal, a little in
    front), waves side to side (±0.35 rad about the forward axis, about WAVE_FREQUENCY) and comes back down;
    the left arm keeps its default pose."""
    plan = _still(rig, len(t))
    u = t / duration
    start, end = 0.25, 0.8
    raise_ = (np.deg2rad(75.0) - _elevation(rig, "right_hand")) * _plateau(u, start, end)
    window = np.clip((u - start) / (end - start), 0.0, 1.0)
    waves = max(1, round(WAVE_FREQUENCY * (end - start) * duration))
    side = 0.35 * np.sin(2.0 * np.pi * waves * window) * np.sin(np.pi * window)
    turn = rotations.multiply(rotations.from_axis_angle(side[:, None] * rig.forward),
                              rotations.from_axis_angle(raise_[:, None] * -rig.left))
    plan.right_hand[:] = _swing_hand(rig, "right_hand", turn)
    return plan


def _elevation(rig: _Rig, hand: str) -> float:
    """Angle of the default hand above the horizontal, seen from the side of its shoulder (−90° hanging)."""
    offset = rig.pos[hand] - rig.shoulders[hand]
    return float(np.arctan2(offset @ rig.up, offset @ rig.forward))


def _swing_hand(rig: _Rig, hand: str, turn: np.ndarray) -> np.ndarray:
    """(T, 3) hand targets: the default hand position turned about its shoulder by `turn` (T, 4). Turning
    keeps the shoulder-hand distance, so the targets stay reachable without straightening the elbow, and
    a turn about the lateral axis keeps the arm's sideways offset, so it suits any shoulder layout."""
    offset = np.broadcast_to(rig.pos[hand] - rig.shoulders[hand], (len(turn), 3))
    return rig.shoulders[hand] + rotations.rotate(turn, offset)


def _plan_torso_twist(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Torso yaw ±TWIST_AMPLITUDE about one cycle per 2 s, eased in and out; root position and feet fixed.
    The torso task outweighs the root's orientation task, so a robot without a waist turns its root."""
    plan = _still(rig, len(t))
    cycles = max(1, round(duration / 2.0))
    ease = _plateau(t / duration, 0.125, 0.875)
    yaw = TWIST_AMPLITUDE * ease * np.sin(2.0 * np.pi * cycles * t / duration)
    turn = rotations.from_axis_angle(yaw[:, None] * rig.up)
    return replace(plan, torso_quat=rotations.multiply(turn, plan.torso_quat), w_torso=_W_TWIST_ROT)


def _plan_step_in_place(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Alternating steps (left foot first, about one per second): the root shifts sideways over the stance
    foot and dips slightly, the other foot rises by STEP_LIFT of the root height, comes down in the same
    place, and the root returns to the middle before the next step."""
    plan = _still(rig, len(t))
    steps = max(2, 2 * round(duration / 2.0))
    phase = t / duration * steps
    step = np.minimum(phase.astype(int), steps - 1)
    u = phase - step
    shift, lift = _plateau(u, 0.3, 0.7), _bump(u, 0.3, 0.7)
    left_swings = step % 2 == 0
    height = rig.root_height
    for swings, swing_foot, stance in ((left_swings, plan.left_foot, "right_foot"),
                                       (~left_swings, plan.right_foot, "left_foot")):
        side = float(np.dot(rig.pos[stance] - rig.pos["root"], rig.left))
        plan.root_pos[swings] += (STEP_SHIFT * side * shift[swings])[:, None] * rig.left
        swing_foot[swings] += (STEP_LIFT * height * lift[swings])[:, None] * rig.up
    plan.root_pos[:, 2] -= _STEP_DIP * height * shift
    return plan


_PLANS: dict[str, Callable[[_Rig, np.ndarray, float], _Plan]] = {
    "stand": _plan_stand, "squat": _plan_squat, "arm_raise": _plan_arm_raise, "wave": _plan_wave,
    "torso_twist": _plan_torso_twist, "step_in_place": _plan_step_in_place,
}


# ---------------------------------------------------------------------------------------------- profiles
def _smoothstep(x: np.ndarray) -> np.ndarray:
    """0 → 1 with zero slope at both ends (continuous velocity at phase changes)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _plateau(u: np.ndarray, rise_end: float, fall_start: float) -> np.ndarray:
    """0 at u = 0, eases to 1 by `rise_end`, holds, eases back to 0 between `fall_start` and u = 1."""
    return _smoothstep(u / rise_end) * (1.0 - _smoothstep((u - fall_start) / (1.0 - fall_start)))


def _bump(u: np.ndarray, start: float, end: float) -> np.ndarray:
    """Raised cosine from 0 to 1 and back over [start, end], 0 outside."""
    x = np.clip((u - start) / (end - start), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * x))


def _cycles(t: np.ndarray, duration: float, period: float) -> np.ndarray:
    """Raised-cosine dips repeated a whole number of times (about `period` s each) over the clip."""
    count = max(1, round(duration / period))
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * count * t / duration))


# ---------------------------------------------------------------------------------------------- robot rig
def _rig(robot: RobotModel) -> _Rig:
    """Ground the default pose and measure the robot: key-body poses, heading and shoulders."""
    m = robot.model
    points = {role: _resolve(robot, name) for role, name in robot.spec.key_bodies.by_role().items()}
    reference = robot.default_qpos()
    free = m.jnt_qposadr[robot.free_joint_id]
    reference[free:free + 3] = _ground(robot, _clip(robot, "reference", 1.0, reference[None])).root_pos[0]
    d = mujoco.MjData(m)
    d.qpos[:] = reference
    mujoco.mj_kinematics(m, d)
    pos = {role: _world(d, p) for role, p in points.items()}
    quat = {role: d.xquat[p.body].copy() for role, p in points.items()}
    up = np.array([0.0, 0.0, 1.0])
    across = pos["left_foot"] - pos["right_foot"]
    across[2] = 0.0
    left = across / np.linalg.norm(across)
    shoulders = {role: d.xpos[limb_root(m, points[role].body, points[other].body)].copy()
                 for role, other in (("left_hand", "right_hand"), ("right_hand", "left_hand"))}
    return _Rig(robot=robot, qpos=reference, points=points, pos=pos, quat=quat, forward=np.cross(left, up),
                left=left, up=up, shoulders=shoulders)


def _resolve(robot: RobotModel, name: str) -> _Point:
    ext = robot.spec.extended(name)
    body = ext.parent if ext else name
    return _Point(body=mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, body),
                  offset=np.array(ext.offset if ext else (0.0, 0.0, 0.0)))


def _world(d: mujoco.MjData, point: _Point) -> np.ndarray:
    return d.xpos[point.body] + d.xmat[point.body].reshape(3, 3) @ point.offset


# ---------------------------------------------------------------------------------------------- tracking
def _track(rig: _Rig, plan: _Plan, dt: float) -> np.ndarray:
    """(T, nq) poses following the plan, each frame's IK warm-started from the previous frame's answer."""
    solver = _Solver(rig.robot, rig.qpos)
    p, q = rig.points, rig.quat
    out = np.empty((len(plan.root_pos), rig.robot.model.nq))
    for i in range(len(out)):
        targets = [
            _Target(p["root"], plan.root_pos[i], q["root"], _W_ROOT_POS, _W_ROOT_ROT),
            _Target(p["torso"], quat=plan.torso_quat[i], w_rot=plan.w_torso),
            _Target(p["left_foot"], plan.left_foot[i], q["left_foot"], _W_FOOT_POS, _W_FOOT_ROT),
            _Target(p["right_foot"], plan.right_foot[i], q["right_foot"], _W_FOOT_POS, _W_FOOT_ROT),
        ]
        targets += [_Target(p[role], hand[i], w_pos=_W_HAND_POS)
                    for role, hand in (("left_hand", plan.left_hand), ("right_hand", plan.right_hand))
                    if not np.isnan(hand[i, 0])]
        if i > 0:
            solver.next_frame(out[i - 2] if i > 1 else None, dt)
        out[i] = solver.solve(targets)
    return out


class _Solver:
    """Levenberg-Marquardt over the free root and the control joints (other joints stay at qpos0).

    It minimises Σ w‖e‖² over the tasks plus _W_POSTURE·‖q − q_default‖² over the control joints, the pull
    towards the default pose that settles the redundant joints (arms without a hand task, waist, wrists)
    the same way on every frame. A step is kept only if it lowers that cost, and the damping adapts, so a
    target the robot cannot reach (a straight knee at its limit, a twist without a waist) leaves the pose
    at the best compromise instead of making the iteration run away. Joint limits, and the per-frame
    speed bound of `next_frame`, are kept by clamping."""

    def __init__(self, robot: RobotModel, qpos: np.ndarray) -> None:
        m = robot.model
        self.model, self.data = m, mujoco.MjData(m)
        free = m.jnt_dofadr[robot.free_joint_id]
        self.dofs = np.concatenate([np.arange(free, free + 6), robot.dof_addr])
        self.qpos_addr = robot.qpos_addr
        self.limits = robot.joint_limits
        self.lower, self.upper = self.limits.T
        self.max_speed = _SPEED_FRACTION * robot.spec.velocity_limit
        self.default = qpos[self.qpos_addr].copy()
        self.qpos = qpos.copy()
        self.damping = _DAMPING
        self.jacp, self.jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self.posture = np.diag(np.r_[np.zeros(6), np.full(len(self.qpos_addr), _W_POSTURE)])
        self.eye = np.eye(len(self.dofs))

    def next_frame(self, before_last: np.ndarray | None, dt: float) -> None:
        """Get ready for the frame after the last answer: bound every joint's move to `max_speed`·dt (an
        answer that would jump to another IK branch is held back to a finite speed instead) and warm-start
        by extrapolating the motion from the answer before last through the last one."""
        current = self.qpos[self.qpos_addr]
        self.lower = np.maximum(self.limits[:, 0], current - self.max_speed * dt)
        self.upper = np.minimum(self.limits[:, 1], current + self.max_speed * dt)
        if before_last is not None:
            velocity = np.zeros(self.model.nv)
            mujoco.mj_differentiatePos(self.model, velocity, 1.0, before_last, self.qpos)
            mujoco.mj_integratePos(self.model, self.qpos, velocity, 1.0)
            self.qpos[self.qpos_addr] = np.clip(self.qpos[self.qpos_addr], self.lower, self.upper)

    def solve(self, targets: list[_Target]) -> np.ndarray:
        """The pose for one frame, starting from the current one (last answer or its extrapolation)."""
        m, d = self.model, self.data
        rows = sum(3 * ((t.pos is not None) + (t.quat is not None)) for t in targets)
        error, trial_error, weight = np.empty(rows), np.empty(rows), np.empty(rows)
        jac = np.empty((rows, len(self.dofs)))
        cost = self._cost(self.qpos, targets, error, weight)
        for _ in range(_ITERATIONS):
            mujoco.mj_comPos(m, d)  # d holds the kinematics of self.qpos; the Jacobians need cdof too
            self._jacobian(targets, jac)
            weighted = jac.T * weight
            gradient = weighted @ error
            gradient[6:] += _W_POSTURE * (self.default - self.qpos[self.qpos_addr])
            hessian = weighted @ jac + self.posture
            step = np.zeros(m.nv)
            step[self.dofs] = np.linalg.solve(hessian + self.damping * self.eye, gradient)
            if np.max(np.abs(step)) < _TOLERANCE:
                break
            trial = self.qpos.copy()
            mujoco.mj_integratePos(m, trial, step, 1.0)
            trial[self.qpos_addr] = np.clip(trial[self.qpos_addr], self.lower, self.upper)
            trial_cost = self._cost(trial, targets, trial_error, weight)
            if trial_cost < cost:
                self.qpos, cost = trial, trial_cost
                error, trial_error = trial_error, error
                self.damping = max(self.damping / 4.0, _DAMPING)
            else:
                self.damping *= 8.0
                if self.damping > _MAX_DAMPING:  # no step lowers the cost: this is the best compromise
                    break
                self._cost(self.qpos, targets, error, weight)  # restore d to the kept pose
        self.damping = _DAMPING
        return self.qpos.copy()

    def _cost(self, qpos: np.ndarray, targets: list[_Target], error: np.ndarray, weight: np.ndarray) -> float:
        """Run the kinematics of `qpos` into self.data, fill the task residuals and return the total cost."""
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        relative, row = np.empty(4), 0
        for target in targets:
            if target.pos is not None:
                error[row:row + 3] = target.pos - _world(d, target.point)
                weight[row:row + 3] = target.w_pos
                row += 3
            if target.quat is not None:
                # world-frame rotation vector taking the current orientation to the target
                mujoco.mju_mulQuat(relative, target.quat, rotations.conjugate(d.xquat[target.point.body]))
                mujoco.mju_quat2Vel(error[row:row + 3], relative, 1.0)
                weight[row:row + 3] = target.w_rot
                row += 3
        posture = qpos[self.qpos_addr] - self.default
        return float(weight @ error**2 + _W_POSTURE * posture @ posture)

    def _jacobian(self, targets: list[_Target], jac: np.ndarray) -> None:
        """Task Jacobians (rows in the order of `_cost`) over the solved degrees of freedom."""
        row = 0
        for target in targets:
            mujoco.mj_jac(self.model, self.data, self.jacp, self.jacr, _world(self.data, target.point),
                          target.point.body)
            for part, active in ((self.jacp, target.pos is not None), (self.jacr, target.quat is not None)):
                if active:
                    jac[row:row + 3] = part[:, self.dofs]
                    row += 3


# ---------------------------------------------------------------------------------------------- output
def _clip(robot: RobotModel, name: str, fps: float, qpos: np.ndarray) -> MotionClip:
    free = robot.model.jnt_qposadr[robot.free_joint_id]
    return MotionClip(name=name, source="synthetic", fps=fps, root_pos=qpos[:, free:free + 3].copy(),
                      root_quat=rotations.make_continuous(rotations.normalize(qpos[:, free + 3:free + 7])),
                      joint_pos=qpos[:, robot.qpos_addr].copy(), synthetic=True)


def _ground(robot: RobotModel, clip: MotionClip) -> MotionClip:
    """Shift the root vertically, per frame, so the lowest point of the feet touches z = 0. The plans only
    ever lift a foot above the other, so the lowest foot point is the stance foot's."""
    root_pos = clip.root_pos.copy()
    root_pos[:, 2] -= forward_kinematics(robot, clip).lowest_foot_z
    return MotionClip(name=clip.name, source=clip.source, fps=clip.fps, root_pos=root_pos,
                      root_quat=clip.root_quat, joint_pos=clip.joint_pos, synthetic=True)
