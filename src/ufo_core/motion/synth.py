"""Embedded default motions: kinematic clips synthesised for any robot from its spec's key bodies.

A new robot should have something to imitate before anyone retargets motion capture to it, so ufo makes a
small set of everyday motions (standing, squatting, raising the arms, waving, twisting, stepping in place)
for whatever `RobotSpec` it is given. There are no per-robot joint tables: each clip is a plan of key-body
targets (root, torso, feet, hands) expressed relative to the robot's own default pose and size, and a
damped-least-squares inverse kinematics on the MuJoCo model turns the plan into joint positions frame by
frame. Afterwards the root is moved vertically so that the lowest point of the stance feet's collision
geometry is exactly at z = 0.

The clips start and end in the default pose, so they loop and blend with each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import forward_kinematics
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

# Weights of the squared task residuals (metres and radians). Feet and root dominate so that the contacts
# hold to well under a millimetre; hands are softer so an unreachable hand target bends, not the legs.
_W_FOOT_POS, _W_FOOT_ROT = 1e4, 1e3
_W_ROOT_POS, _W_ROOT_ROT = 1e4, 1e2
_W_TORSO_ROT, _W_TWIST_ROT = 1e2, 1e3
_W_HAND_POS = 1e3
# Pull of every control joint towards its default position: resolves the redundancy (arms without a hand
# task, waist, wrists) the same way on every frame, which is what keeps the clips smooth.
_POSTURE_GAIN = 0.5
# Levenberg-Marquardt damping of each step: keeps steps finite near singular poses (straight knees).
_DAMPING = 0.1
_MAX_STEP = 0.25  # radians (or metres) per iteration, largest component
_TOLERANCE = 1e-7
_FIRST_FRAME_ITERATIONS, _FRAME_ITERATIONS = 100, 30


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
    reach: dict[str, float]  # same keys -> chain length from the shoulder to the hand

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
def synthesize_default_motions(robot: RobotModel, *, fps: float = 50.0, seconds: float = 4.0) -> list[MotionClip]:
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
    return _ground(rig.robot, _clip(rig.robot, name, fps, _track(rig, plan)))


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
    """Both hands swing forward and up to 60° above horizontal in front of the shoulders, hold, and return."""
    plan = _still(rig, len(t))
    lift = _plateau(t / duration, 0.35, 0.65)
    elevation = np.deg2rad(60.0)
    direction = np.cos(elevation) * rig.forward + np.sin(elevation) * rig.up
    for role, out in (("left_hand", plan.left_hand), ("right_hand", plan.right_hand)):
        top = 0.65 * rig.reach[role] * direction
        out[:] = rig.shoulders[role] + _arc(rig.pos[role] - rig.shoulders[role], np.tile(top, (len(t), 1)), lift)
    return plan


def _plan_wave(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """The right hand goes up beside the head, waves side to side (about 1.25 Hz, ±0.4 rad about the forward
    axis through the shoulder) and comes back down; the left arm keeps its default pose."""
    plan = _still(rig, len(t))
    u = t / duration
    raise_, start, end = _plateau(u, 0.25, 0.8), 0.25, 0.8
    up = _unit(0.3 * rig.forward - 0.4 * rig.left + rig.up)  # a little forward and outward of the shoulder
    window = np.clip((u - start) / (end - start), 0.0, 1.0)
    waves = max(1, round(1.0 * (end - start) * duration))
    swing = 0.4 * np.sin(2.0 * np.pi * waves * window) * np.sin(np.pi * window)
    hand = 0.65 * rig.reach["right_hand"] * rotations.rotate(
        rotations.from_axis_angle(swing[:, None] * rig.forward), np.broadcast_to(up, (len(t), 3)))
    shoulder = rig.shoulders["right_hand"]
    plan.right_hand[:] = shoulder + _arc(rig.pos["right_hand"] - shoulder, hand, raise_)
    return plan


def _plan_torso_twist(rig: _Rig, t: np.ndarray, duration: float) -> _Plan:
    """Torso yaw ±TWIST_AMPLITUDE about one cycle per 2 s, eased in and out; root position and feet fixed.
    The torso task outweighs the root's orientation task, so a robot without a waist turns its root."""
    plan = _still(rig, len(t))
    cycles = max(1, round(duration / 2.0))
    ease = _plateau(t / duration, 0.125, 0.875)
    yaw = TWIST_AMPLITUDE * ease * np.sin(2.0 * np.pi * cycles * t / duration)
    turn = rotations.from_axis_angle(yaw[:, None] * rig.up)
    return _Plan(root_pos=plan.root_pos, torso_quat=rotations.multiply(turn, plan.torso_quat),
                 left_foot=plan.left_foot, right_foot=plan.right_foot, left_hand=plan.left_hand,
                 right_hand=plan.right_hand, w_torso=_W_TWIST_ROT)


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
    plan.root_pos[:, 2] -= 0.03 * height * shift  # bent stance knee: keeps the shifted leg off its singularity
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


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _arc(start: np.ndarray, end: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Offsets from a shoulder that turn from `start` (3,) towards `end` (T, 3) by the fraction s (T,) of the
    angle between them, with the length interpolated: a hand moved this way swings around the shoulder
    instead of cutting through the body as a straight line would."""
    axis = np.cross(start, end)
    sin = np.linalg.norm(axis, axis=-1)
    angle = np.arctan2(sin, end @ start)
    axis = axis / np.maximum(sin, 1e-12)[:, None]
    turned = rotations.rotate(rotations.from_axis_angle(axis * (s * angle)[:, None]), np.broadcast_to(_unit(start), end.shape))
    length = (1.0 - s) * np.linalg.norm(start) + s * np.linalg.norm(end, axis=-1)
    return turned * length[:, None]


# ---------------------------------------------------------------------------------------------- robot rig
def _rig(robot: RobotModel) -> _Rig:
    """Ground the default pose and measure the robot: key-body poses, heading, shoulders and arm reach."""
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
    left = _unit(across - across[2] * up)
    shoulders, reach = {}, {}
    for role, other in (("left_hand", "right_hand"), ("right_hand", "left_hand")):
        shoulder = _shoulder(m, points[role].body, points[other].body)
        shoulders[role] = d.xpos[shoulder].copy()
        chain = float(np.linalg.norm(points[role].offset))
        body = points[role].body
        while body != shoulder:
            chain += float(np.linalg.norm(m.body_pos[body]))
            body = int(m.body_parentid[body])
        reach[role] = max(chain, float(np.linalg.norm(pos[role] - shoulders[role])))
    return _Rig(robot=robot, qpos=reference, points=points, pos=pos, quat=quat, forward=np.cross(left, up),
                left=left, up=up, shoulders=shoulders, reach=reach)


def _resolve(robot: RobotModel, name: str) -> _Point:
    ext = robot.spec.extended(name)
    body = ext.parent if ext else name
    return _Point(body=mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, body),
                  offset=np.array(ext.offset if ext else (0.0, 0.0, 0.0)))


def _shoulder(m: mujoco.MjModel, hand: int, other_hand: int) -> int:
    """The first body of the hand's own chain: the child, towards the hand, of the body both hands hang from."""
    shared = {other_hand}
    body = other_hand
    while body:
        body = int(m.body_parentid[body])
        shared.add(body)
    body = hand
    while int(m.body_parentid[body]) not in shared:
        body = int(m.body_parentid[body])
    return body


def _world(d: mujoco.MjData, point: _Point) -> np.ndarray:
    return d.xpos[point.body] + d.xmat[point.body].reshape(3, 3) @ point.offset


# ---------------------------------------------------------------------------------------------- tracking
def _track(rig: _Rig, plan: _Plan) -> np.ndarray:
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
        if i >= 2:
            solver.predict(out[i - 2])
        out[i] = solver.solve(targets, _FIRST_FRAME_ITERATIONS if i == 0 else _FRAME_ITERATIONS)
    return out


class _Solver:
    """Damped least squares over the free root and the control joints (other joints stay at qpos0).

    Each iteration minimises Σ w‖J·δ − e‖² + w_posture‖q + δ − q_default‖² + λ‖δ‖², so the fixed point
    trades the tasks against the pull towards the default pose; joint limits are enforced by clamping."""

    def __init__(self, robot: RobotModel, qpos: np.ndarray) -> None:
        m = robot.model
        self.model, self.data = m, mujoco.MjData(m)
        free = m.jnt_dofadr[robot.free_joint_id]
        self.dofs = np.concatenate([np.arange(free, free + 6), robot.dof_addr])
        self.joints = np.arange(6, len(self.dofs))  # positions of the control joints within self.dofs
        self.qpos_addr = robot.qpos_addr
        self.lower, self.upper = robot.joint_limits.T
        self.default = qpos[self.qpos_addr].copy()
        self.qpos = qpos.copy()
        self.jacp, self.jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self.step = np.zeros(m.nv)
        self.damping = _DAMPING * np.eye(len(self.dofs))

    def predict(self, previous: np.ndarray) -> None:
        """Warm start: extrapolate the motion from the previous answer to the current one."""
        velocity = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(self.model, velocity, 1.0, previous, self.qpos)
        mujoco.mj_integratePos(self.model, self.qpos, velocity, 1.0)
        self.qpos[self.qpos_addr] = np.clip(self.qpos[self.qpos_addr], self.lower, self.upper)

    def solve(self, targets: list[_Target], iterations: int) -> np.ndarray:
        m, d, n = self.model, self.data, len(self.dofs)
        rows = sum(3 * ((t.pos is not None) + (t.quat is not None)) for t in targets)
        jac, error, weight = np.empty((rows, n)), np.empty(rows), np.empty(rows)
        relative = np.empty(4)
        for _ in range(iterations):
            d.qpos[:] = self.qpos
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            row = 0
            for target in targets:
                point = _world(d, target.point)
                mujoco.mj_jac(m, d, self.jacp, self.jacr, point, target.point.body)
                if target.pos is not None:
                    jac[row:row + 3] = self.jacp[:, self.dofs]
                    error[row:row + 3] = target.pos - point
                    weight[row:row + 3] = target.w_pos
                    row += 3
                if target.quat is not None:
                    jac[row:row + 3] = self.jacr[:, self.dofs]
                    # world-frame rotation vector taking the current orientation to the target
                    mujoco.mju_mulQuat(relative, target.quat, rotations.conjugate(d.xquat[target.point.body]))
                    mujoco.mju_quat2Vel(error[row:row + 3], relative, 1.0)
                    weight[row:row + 3] = target.w_rot
                    row += 3
            weighted = jac.T * weight
            posture = np.zeros(n)
            posture[self.joints] = _POSTURE_GAIN * (self.default - self.qpos[self.qpos_addr])
            delta = posture + np.linalg.solve(weighted @ jac + self.damping, weighted @ (error - jac @ posture))
            largest = float(np.max(np.abs(delta)))
            if largest > _MAX_STEP:
                delta *= _MAX_STEP / largest
            self.step[self.dofs] = delta
            mujoco.mj_integratePos(m, self.qpos, self.step, 1.0)
            self.qpos[self.qpos_addr] = np.clip(self.qpos[self.qpos_addr], self.lower, self.upper)
            if largest < _TOLERANCE:
                break
        return self.qpos.copy()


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
