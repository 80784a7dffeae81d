"""Retarget a motion from one robot to another: keypoint inverse kinematics on the target's MuJoCo model.

A robot without motion data gets some from a robot that has it (the 40 LAFAN1 G1 clips, say). Joint angles
do not carry over between robots (other joints, axes, zero poses, proportions), but what the body does does:
where the feet, knees, hands, elbows and head are and how the pelvis, torso, feet and hands turn. Per frame:

1. Forward kinematics of the source clip gives the world poses of its keypoints (`Skeleton`). They come from
   each RobotSpec's key bodies; knees and elbows, and the hip and shoulder centres the limbs turn about, are
   found in the kinematic tree (`_bending_joint`, `_pivot`), so no per-robot table is needed.
2. Target keypoints. The root and the feet are scaled about the world origin by s = target leg length /
   source leg length, so the legs can reach. Feet are planted (`plant_feet`, the default): a source foot is
   in stance where its lowest point is within `CONTACT_HEIGHT` of the ground and slower than `STANCE_SPEED`,
   or in the ground next to such a frame (`source_stance`); a target foot in stance gets its sole on the
   ground and is held where it landed (the source foot's own slide, up to `MAX_SLIDE`, is taken out and given
   back through the next swing: `planted_offset`); in swing its sole is at s times the source's clearance.
   The foot's target height is its sole's, not its ankle's (`sole_drop`): feet do not scale with the legs,
   and K1's, pitched toe-down as G1's are in a step, reach 2–3 cm lower, so following the scaled ankles made
   the swing foot the lowest, put it on the ground and dragged it (95th percentile of stance sliding 1.8 m/s
   on a LAFAN1 walk, against 0.17 m/s planted). The root stands higher by how much the target's ankles sit
   higher above its soles than the scaled source's, and its height is a soft target (`ROOT_HEIGHT_COST`).
   Elbows, hands and the head follow the source's segment *directions* from the target's own shoulders and
   torso, with the target's own segment lengths, so limbs of other proportions still point the same way;
   thighs turn away from the default pose as the source's do (a hip centre need not sit above its knee).
   Orientations carry over through reference frames that mean the same on every robot (the world axes of
   the default pose; for hands, the forearm and the elbow's axis), so body-frame conventions and different
   default arm postures do not matter.
3. mink solves the differential IK (a QP per iteration): weighted frame tasks on the keypoints, a posture cost
   towards the previous frame's answer (smoothness) and a weaker one towards the default pose (settles joints
   no task constrains); joint limits, joint velocity limits (between frames) and collision avoidance between
   arms, trunk and legs are constraints. Each frame is warm-started from the previous answer. A frame that
   still ends with two guarded geoms more than `PENETRATION_TOLERANCE` inside each other gets up to
   `SEPARATION_ITERATIONS` more iterations (`Retargeted.separated_frames`; `penetrating_frames` counts those
   it could not clear), so the check in `ufo_core.motion.plausibility` sees no self-penetration there.
4. The root moves vertically, per frame, so that the lowest point of the feet's collision geometry is on the
   ground when a source foot is in stance, and at s times the source's lowest point in flight, so jumps keep
   their scaled height. (With `plant_feet=False` it is at s·max(0, h − CONTACT_HEIGHT), h the source's lowest
   foot point, and the feet follow the scaled source ankles: the retargeter as it was, for comparison.)

The result is a normal clip for the target robot; `ufo_core.motion.plausibility` checks it, and
`Retargeted.keypoint_error` says how far each keypoint is from its target.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np

from ufo_core import rotations
from ufo_core.errors import ConfigError
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import clip_qpos, foot_geoms, forward_kinematics, limb_root, lowest_world_z
from ufo_core.motion.plausibility import FEET, FootContacts, foot_contacts, true_runs
from ufo_core.robot.model import RobotModel

#: Keypoints tracked by the IK, in report order.
TRACKED = ("root", "torso", "head", "left_knee", "right_knee", "left_foot", "right_foot", "left_elbow",
           "right_elbow", "left_hand", "right_hand")
#: Position and orientation costs of each tracked keypoint (per metre and per radian of error). The root and
#: the feet dominate: they carry the balance and the ground contact. Knees and elbows only set the bend plane
#: of a limb, so they are soft; so is the head, which a robot without neck joints cannot aim. Robots without a
#: waist share one body for root and torso; its orientation is then the compromise of pelvis and torso.
#: Hand orientation applies only to robots with a wrist (`Skeleton.wrists`).
COSTS: dict[str, tuple[float, float]] = {
    "root": (10.0, 5.0), "torso": (0.0, 2.0), "head": (0.5, 0.0),
    "left_knee": (1.0, 0.0), "right_knee": (1.0, 0.0), "left_foot": (10.0, 2.0), "right_foot": (10.0, 2.0),
    "left_elbow": (1.0, 0.0), "right_elbow": (1.0, 0.0), "left_hand": (2.0, 0.5), "right_hand": (2.0, 0.5),
}
#: With planted feet, the cost of the root's height (along the pelvis's up axis, mink's frame tasks weigh errors
#: in the body's frame), per metre; its horizontal position keeps COSTS["root"].
ROOT_HEIGHT_COST = 1.0
#: Posture costs: towards the previous frame's answer (smoothness) and towards the default pose.
SMOOTHNESS_COST, DEFAULT_POSE_COST = 0.01, 0.001
#: A source foot this close to the ground (m, lowest point of its collision geometry) and slower than
#: STANCE_SPEED (m/s, its contact point horizontally) is planted (`source_stance`).
CONTACT_HEIGHT, STANCE_SPEED = 0.02, 0.3
#: A planted foot is held where it landed against a source foot that slides up to this far (m) in one stance.
MAX_SLIDE = 0.1
#: QP iterations per frame (warm-started: two or three reach the fixed point) and for the first frame.
ITERATIONS, FIRST_FRAME_ITERATIONS = 3, 60
#: Levenberg-Marquardt damping of the QP: keeps steps finite near straight knees and elbows.
DAMPING = 1e-3
#: Collision avoidance (m): geoms kept this far apart, and the distance at which the constraint engages.
CLEARANCE, CLEARANCE_DETECTION = 0.01, 0.05
#: A frame that ends with two guarded geoms deeper than this inside each other (m; the depth
#: `ufo_core.motion.plausibility` starts counting) gets up to SEPARATION_ITERATIONS more QP iterations.
PENETRATION_TOLERANCE, SEPARATION_ITERATIONS = 1e-3, 10
#: Keypoints placed by direction -> the keypoint their target hangs from.
_ANCHORS = {"left_knee": "left_hip", "right_knee": "right_hip", "left_elbow": "left_shoulder",
            "right_elbow": "right_shoulder", "left_hand": "left_elbow", "right_hand": "right_elbow", "head": "torso"}
#: Joint excursion (rad) for locating hip and shoulder centres.
_PIVOT_STEP = 0.3
_LIMBS = (("left_knee", "left_hip", "left_foot"), ("right_knee", "right_hip", "right_foot"),
          ("left_elbow", "left_shoulder", "left_hand"), ("right_elbow", "right_shoulder", "right_hand"))
_ANCHOR_ROLES = ("torso", "left_hip", "right_hip", "left_shoulder", "right_shoulder")
_ORIENTED = ("root", "torso", "left_foot", "right_foot", "left_hand", "right_hand")


@dataclass(frozen=True)
class Keypoint:
    """A point rigidly attached to a model body: `offset` (m) in that body's frame."""

    body: int
    offset: np.ndarray

    def world(self, d: mujoco.MjData) -> np.ndarray:
        return d.xpos[self.body] + d.xmat[self.body].reshape(3, 3) @ self.offset


@dataclass(frozen=True)
class Skeleton:
    """A robot's keypoints and proportions, measured in its default pose with the feet on the ground.

    `points` holds the tracked keypoints plus the limb roots (hips, shoulders) that anchor the chains, and
    `pose_pos` their world positions in the default pose. `frames` gives, for each oriented keypoint, the
    rotation from its body's frame to a reference frame whose meaning is the same on every robot: the world
    axes in the default pose for root, torso and feet (every default pose stands upright with level soles),
    and for the hands a frame along the forearm and the elbow's hinge axis, because default arm postures
    differ (G1's forearms point forward, K1's hang). `leg_length` is hip → knee → ankle plus the ankle's
    height above the sole, a size that does not depend on the pose. `wrists`: whether a joint turns the hand
    relative to the forearm (G1 yes; K1, H1, T1 no: their hand body is the forearm).
    """

    robot: RobotModel
    points: dict[str, Keypoint]
    pose_pos: dict[str, np.ndarray]
    frames: dict[str, np.ndarray]
    leg_length: float
    wrists: bool

    def segment(self, role: str) -> float:
        """Length of the segment from `role`'s anchor to `role` in the default pose."""
        return float(np.linalg.norm(self.pose_pos[role] - self.pose_pos[_ANCHORS[role]]))

    def trajectories(self, clip: MotionClip) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """World positions (T, 3) of every keypoint and reference-frame orientations (T, 4) of the oriented
        ones."""
        m = self.robot.model
        d = mujoco.MjData(m)
        pos = {role: np.empty((clip.num_frames, 3)) for role in self.points}
        quat = {role: np.empty((clip.num_frames, 4)) for role in _ORIENTED}
        for t, qpos in enumerate(clip_qpos(self.robot, clip)):
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            for role, point in self.points.items():
                pos[role][t] = point.world(d)
            for role in _ORIENTED:
                quat[role][t] = d.xquat[self.points[role].body]
        return pos, {role: rotations.multiply(q, self.frames[role][None]) for role, q in quat.items()}


def skeleton(robot: RobotModel) -> Skeleton:
    """Find the keypoints of a robot from its spec's key bodies and its kinematic tree."""
    m, spec = robot.model, robot.spec
    keys = spec.key_bodies.by_role()
    points = {role: _key_point(robot, keys[role]) for role in
              ("root", "torso", "head", "left_foot", "right_foot", "left_hand", "right_hand")}
    d = mujoco.MjData(m)
    d.qpos[:] = robot.default_qpos()
    mujoco.mj_kinematics(m, d)
    hinges = {}
    for knee, root, end in _LIMBS:
        other = end.replace("left", "right") if end.startswith("left") else end.replace("right", "left")
        limb = limb_root(m, points[end].body, points[other].body)
        hinges[knee] = _bending_joint(robot, d, Keypoint(limb, np.zeros(3)), points[end], role=knee)
        points[knee] = Keypoint(int(m.jnt_bodyid[hinges[knee]]), m.jnt_pos[hinges[knee]].copy())
        points[root] = _pivot(robot, d, limb, points[knee])
    pos = {role: p.world(d) for role, p in points.items()}
    frames = {role: rotations.conjugate(d.xquat[points[role].body]) for role in _ORIENTED}
    for side in ("left", "right"):
        forearm = pos[f"{side}_hand"] - pos[f"{side}_elbow"]
        upper = pos[f"{side}_elbow"] - pos[f"{side}_shoulder"]
        axis = d.xaxis[hinges[f"{side}_elbow"]].copy()
        if np.dot(axis, np.cross(upper, forearm)) < 0:
            axis = -axis  # the same sense of bending on every robot
        reference = _frame(forearm, axis)
        frames[f"{side}_hand"] = rotations.multiply(frames[f"{side}_hand"], reference)
    sole = float(np.min(forward_kinematics(robot, _pose_clip(robot)).foot_z))
    for role in pos:
        pos[role][2] -= sole  # the default pose with the lowest sole point at z = 0
    legs = [np.linalg.norm(pos[f"{s}_hip"] - pos[f"{s}_knee"]) + np.linalg.norm(pos[f"{s}_knee"] - pos[f"{s}_foot"])
            + pos[f"{s}_foot"][2] for s in ("left", "right")]
    wrists = all(points[f"{s}_hand"].body != points[f"{s}_elbow"].body for s in ("left", "right"))
    return Skeleton(robot=robot, points=points, pose_pos=pos, frames=frames, leg_length=float(np.mean(legs)),
                    wrists=wrists)


def _frame(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Quaternion of the right-handed frame with x along `x` and y along `y` made orthogonal to it."""
    x = x / np.linalg.norm(x)
    y = y - np.dot(y, x) * x
    y = y / np.linalg.norm(y)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, np.cross(x, y)]).ravel())
    return quat


def _key_point(robot: RobotModel, name: str) -> Keypoint:
    """A key body as a keypoint. A hand that is a plain model body is taken at its centre of mass: some
    robots' last arm link is the whole forearm with its origin at the elbow (Booster K1), where the origin
    would put the hand at the elbow."""
    ext = robot.spec.extended(name)
    if ext is not None:
        return Keypoint(_body_id(robot, ext.parent), np.array(ext.offset, dtype=float))
    body = _body_id(robot, name)
    is_hand = name in (robot.spec.key_bodies.left_hand, robot.spec.key_bodies.right_hand)
    return Keypoint(body, robot.model.body_ipos[body].copy() if is_hand else np.zeros(3))


def _body_id(robot: RobotModel, name: str) -> int:
    return mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, name)


def _bending_joint(robot: RobotModel, d: mujoco.MjData, root: Keypoint, end: Keypoint, *, role: str) -> int:
    """The knee (or elbow) joint of a limb: the hinge in the chain from `root` to `end` that changes the
    root-to-end distance most when swept over its range from the default pose. Hip and shoulder joints turn the
    limb about its root and twist joints turn it about its own axis; only the bending joint shortens it."""
    m = robot.model
    chain, body = [], end.body
    while body != root.body:
        chain.append(body)
        body = int(m.body_parentid[body])
    best, best_spread = None, 0.0
    base = d.qpos.copy()
    for b in chain:
        for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                continue
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi)
            lengths = []
            for angle in np.linspace(lo, hi, 9):
                d.qpos[:] = base
                d.qpos[m.jnt_qposadr[j]] = angle
                mujoco.mj_kinematics(m, d)
                lengths.append(np.linalg.norm(end.world(d) - root.world(d)))
            if (spread := max(lengths) - min(lengths)) > best_spread:
                best, best_spread = j, spread
    d.qpos[:] = base
    mujoco.mj_kinematics(m, d)
    if best is None:
        raise ConfigError(f"robot '{robot.spec.name}': no hinge between {m.body(root.body).name} and "
                          f"{m.body(end.body).name} bends the limb, so there is no {role.split('_')[1]} to "
                          "retarget to; check key_bodies", field="key_bodies")
    return best


def _pivot(robot: RobotModel, d: mujoco.MjData, limb: int, middle: Keypoint) -> Keypoint:
    """The hip (or shoulder) centre: the point of the limb's parent body that the knee (elbow) keeps its
    distance from when the joints above it move, a least-squares sphere fit (biomechanics' functional joint
    centre). Limb roots differ between robots: K1's first shoulder link sits 7 cm inside the point its arm
    turns about, and G1's hip axes do not meet in one point."""
    m = robot.model
    parent = int(m.body_parentid[limb])
    joints, body = [], int(m.body_parentid[middle.body])
    while body != parent:
        joints += [j for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
                   if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        body = int(m.body_parentid[body])
    base = d.qpos.copy()
    local = []
    # every combination of −δ, 0, +δ on each joint about the default pose: the fit is local to the posture the
    # limb works in, and mirror-symmetric limbs get mirror-symmetric centres
    for steps in itertools.product((-_PIVOT_STEP, 0.0, _PIVOT_STEP), repeat=len(joints)):
        d.qpos[:] = base
        for j, step in zip(joints, steps, strict=True):
            d.qpos[m.jnt_qposadr[j]] += step
        mujoco.mj_kinematics(m, d)
        local.append(d.xmat[parent].reshape(3, 3).T @ (middle.world(d) - d.xpos[parent]))
    d.qpos[:] = base
    mujoco.mj_kinematics(m, d)
    samples = np.array(local)
    # |p|² = 2 c·p + k for points p on a sphere about c
    system = np.column_stack([2.0 * samples, np.ones(len(samples))])
    solution, _, rank, _ = np.linalg.lstsq(system, (samples**2).sum(axis=1), rcond=None)
    if rank < 4:  # a single joint above the knee moves it on a circle: keep the limb's first body
        return Keypoint(limb, np.zeros(3))
    return Keypoint(parent, solution[:3])


def _pose_clip(robot: RobotModel) -> MotionClip:
    qpos = robot.default_qpos()
    return MotionClip(name="default", source="default pose", fps=1.0, root_pos=qpos[None, :3],
                      root_quat=qpos[None, 3:7], joint_pos=qpos[None, robot.qpos_addr])


@dataclass(frozen=True)
class Targets:
    """Per-frame keypoint targets for the target robot (world frame, before the vertical grounding shift).
    Knees, elbows, hands and head are stored as source directions scaled to the target's segment lengths
    (`reach`): their absolute targets depend on where the target's own hips, shoulders and torso are, so the
    solver completes them every iteration."""

    pos: dict[str, np.ndarray]  # root and feet: (T, 3) absolute
    reach: dict[str, np.ndarray]  # (T, 3) offset from the anchor keypoint
    quat: dict[str, np.ndarray]  # (T, 4) w, x, y, z
    foot_height: np.ndarray  # (T,) where the lowest foot point must be
    stance: np.ndarray  # (T, 2) whether the source's left and right foot are planted (`source_stance`)


def targets(source: Skeleton, target: Skeleton, clip: MotionClip, *, plant_feet: bool = True) -> Targets:
    """Target keypoints for every frame of a source clip (steps 2 and 4 of the module docstring)."""
    pos, quat = source.trajectories(clip)
    scale = target.leg_length / source.leg_length
    lower = {role: scale * pos[role] for role in ("root", "left_foot", "right_foot")}
    reach = {role: (target.segment(role) / max(source.segment(role), 1e-6)) * (pos[role] - pos[_ANCHORS[role]])
             for role in _ANCHORS}
    for knee in ("left_knee", "right_knee"):
        # thighs turn from the default pose: every default pose stands on near-straight legs, but the hip centre
        # need not sit above the knee (H1's knees are 11 cm outboard of it), so the source's direction would not do
        hip = _ANCHORS[knee]
        reach[knee] = target.segment(knee) * _swing(_unit(source.pose_pos[knee] - source.pose_pos[hip]),
                                                     _unit(pos[knee] - pos[hip]),
                                                     _unit(target.pose_pos[knee] - target.pose_pos[hip]))
    # the target body takes the source's reference-frame orientation: body = reference · (body→reference)⁻¹
    turned = {role: rotations.multiply(quat[role], rotations.conjugate(target.frames[role])[None])
              for role in _ORIENTED}
    contacts = foot_contacts(source.robot, clip)
    stance = source_stance(contacts)
    if not plant_feet:
        lowest = contacts.height.min(axis=1)
        return Targets(pos=lower, reach=reach, quat=turned, stance=stance,
                       foot_height=scale * np.maximum(0.0, lowest - CONTACT_HEIGHT))
    # each foot's sole, not its ankle, follows the source's: on the ground in stance, at the scaled clearance in
    # swing (feet do not scale with the legs: K1's, pitched toe-down like G1's, reach 2–3 cm lower); and a
    # planted foot stays where it landed, whatever the source's own foot slid
    sole = np.where(stance, 0.0, scale * np.maximum(0.0, contacts.height))
    # the body stands as much higher as the target's ankles are above its soles beyond the scaled source's (K1:
    # 3.8 cm against 0.689 × 3.5 cm): otherwise the legs bend that much more than the source's
    lower["root"][:, 2] += np.mean([target.pose_pos[f][2] - scale * source.pose_pos[f][2] for f in FEET])
    for i, foot in enumerate(FEET):
        lower[foot][:, :2] -= scale * planted_offset(contacts.velocity[:, i, :2], stance[:, i], clip.fps)
        lower[foot][:, 2] = sole[:, i] + sole_drop(target, foot, turned[foot])
    return Targets(pos=lower, reach=reach, quat=turned, foot_height=sole.min(axis=1), stance=stance)


def planted_offset(velocity: np.ndarray, stance: np.ndarray, fps: float) -> np.ndarray:
    """(T, 2): how far (m) a foot's contact point has slid horizontally since its stance phase began, for a
    foot with contact-point velocity `velocity` (T−1, 2) and stance frames `stance` (T,); at most MAX_SLIDE
    (a longer slide is a step the source means, a shuffle or a dance slide). Through the swing that follows it
    returns linearly to 0, so subtracting it from the foot's path holds a planted foot still and gives back
    the source's path by the next landing."""
    frames = len(stance)
    out = np.zeros((frames, 2))
    held = np.zeros(2)
    for t in range(1, frames):
        if stance[t] and stance[t - 1]:
            held = held + velocity[t - 1] / fps
            norm = np.linalg.norm(held)
            if norm > MAX_SLIDE:
                held *= MAX_SLIDE / norm
            out[t] = held
        elif not stance[t]:
            held = np.zeros(2)
    t = 0
    while t < frames:
        if stance[t]:
            t += 1
            continue
        end = t
        while end < frames and not stance[end]:
            end += 1
        last = out[t - 1] if t > 0 else np.zeros(2)
        out[t:end] = last * ((end - np.arange(t, end)) / (end - t + 1))[:, None]
        t = end
    return out


def source_stance(contacts: FootContacts) -> np.ndarray:
    """(T, 2) whether each source foot is planted: its lowest point within CONTACT_HEIGHT of the ground (recorded
    data sinks and floats by a centimetre or two) and that point slower than STANCE_SPEED horizontally on both
    sides of the frame. Height alone cannot tell: LAFAN1 G1 walks swing the foot 1–3 cm above the ground, as
    high as their planted feet float, but at 1–2.7 m/s where a planted foot moves at 0.01–0.2. A stance phase
    also takes in the frames around it in which the foot is in the ground however fast it moves: LAFAN1 G1 runs
    land a foot 4–10 mm deep at 1–2 m/s and skid it to rest over two or three frames."""
    slip = np.concatenate([contacts.slip[:1], contacts.slip, contacts.slip[-1:]])
    around = np.maximum(slip[:-1], slip[1:])
    planted = (contacts.height <= CONTACT_HEIGHT) & (around <= STANCE_SPEED)
    for foot in range(planted.shape[1]):
        sunk = contacts.height[:, foot] <= 0.0
        for start, end in true_runs(sunk):
            if planted[max(start - 1, 0):end + 1, foot].any():
                planted[start:end, foot] = True
    return planted


def sole_drop(target: Skeleton, foot: str, quat: np.ndarray) -> np.ndarray:
    """(T,): how far (m) the lowest point of the target foot's collision geometry lies below its keypoint with
    the foot body turned by `quat` (T, 4)."""
    m, point = target.robot.model, target.points[foot]
    geoms = foot_geoms(target.robot, foot)
    body = np.empty((len(quat), 9))
    for t, q in enumerate(quat):
        mujoco.mju_quat2Mat(body[t], q)
    body = body.reshape(-1, 3, 3)
    local = np.empty((len(geoms), 3, 3))
    for k, g in enumerate(geoms):
        mujoco.mju_quat2Mat(local[k].reshape(9), m.geom_quat[g])
    xmat = np.einsum("tij,gjk->tgik", body, local)
    centre = np.einsum("tij,gj->tgi", body, m.geom_pos[geoms] - point.offset)
    low = lowest_world_z(m, geoms, centre, xmat)
    return -np.nanmin(low, axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _swing(start: np.ndarray, end: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(T, 3): `v` turned by the shortest rotation taking unit vector `start` to each row of `end` (T, 3)."""
    axis = np.cross(start, end)
    sin, cos = np.linalg.norm(axis, axis=1, keepdims=True), end @ start
    angle = np.arctan2(sin[:, 0], cos)
    axis = np.where(sin > 1e-9, axis / np.maximum(sin, 1e-12), 0.0)
    return rotations.rotate(rotations.from_axis_angle(axis * angle[:, None]), np.broadcast_to(v, end.shape))


@dataclass(frozen=True)
class Retargeted:
    """A retargeted clip and what the solver reached: per-keypoint distance from the targets (m, per frame,
    measured before the vertical grounding shift, which `ground_shift` reports), the leg-length scale, how
    many frames needed the speed (or, rarer, the collision) constraint dropped for the QP to have a solution,
    how many needed the extra separating iterations, and how many still ended with two guarded geoms more
    than PENETRATION_TOLERANCE inside each other."""

    clip: MotionClip
    keypoint_error: dict[str, np.ndarray]
    ground_shift: np.ndarray
    scale: float
    relaxed_frames: int
    separated_frames: int = 0
    penetrating_frames: int = 0


def retarget(clip: MotionClip, source: Skeleton, target: Skeleton, *, avoid_self_collision: bool = True,
             plant_feet: bool = True) -> Retargeted:
    """Retarget `clip` (a validated clip of the source robot) to the target robot, at the clip's own rate.

    `avoid_self_collision` keeps each arm's collision geoms off the trunk, the legs and the other arm, the two
    legs off each other and off the trunk: a robot with wider hips than the source's puts its hands into them
    otherwise, and a thigh lifted high in a fall or a kick meets the trunk. `plant_feet` puts the feet the
    source has planted on the ground and holds them there (module docstring, step 2); without it the feet
    follow the source's scaled ankles, as the retargeter did before, which drags K1's and T1's swing feet along
    the ground."""
    import mink

    robot = target.robot
    goal = targets(source, target, clip, plant_feet=plant_feet)
    model, sites = _site_model(target)
    configuration = mink.Configuration(model)
    # without a wrist the forearm's orientation follows from the elbow and hand positions; an orientation task
    # there would fight them
    costs = {role: (p, 0.0 if role.endswith("_hand") and not target.wrists else r) for role, (p, r) in COSTS.items()}
    if plant_feet:
        # the root's height only sets how far the legs bend (the grounding step moves the body vertically
        # afterwards): soft, so that a leg that cannot reach its planted foot lowers the root instead
        costs["root"] = (np.array([costs["root"][0], costs["root"][0], ROOT_HEIGHT_COST]), costs["root"][1])
    tasks = {role: mink.FrameTask(sites[role], "site", position_cost=costs[role][0],
                                  orientation_cost=costs[role][1], lm_damping=1.0) for role in TRACKED}
    smooth, default = mink.PostureTask(model, cost=SMOOTHNESS_COST), mink.PostureTask(model, cost=DEFAULT_POSE_COST)
    default.set_target(robot.default_qpos())
    hard = [mink.ConfigurationLimit(model)]
    speed = mink.VelocityLimit(model, {j.name: j.velocity_limit for j in robot.spec.joints})
    apart = [_separating_limit(mink, model, _collision_pairs(target), robot.default_qpos())] if avoid_self_collision \
        else []
    q = robot.default_qpos()
    q[:3], q[3:7] = goal.pos["root"][0], goal.quat["root"][0]
    configuration.update(q)
    out = np.empty((clip.num_frames, model.nq))
    relaxed = separated = penetrating = 0
    for t in range(clip.num_frames):
        smooth.set_target(configuration.q)
        for role in ("root", "left_foot", "right_foot"):
            tasks[role].set_target(_se3(mink, goal.quat[role][t], goal.pos[role][t]))
        # the first frame starts from the default pose: free of the speed limit, and more iterations
        steps, limits = (FIRST_FRAME_ITERATIONS, hard + apart) if t == 0 else (ITERATIONS, [*hard, *apart, speed])
        relaxed_now = False
        for _ in range(steps):
            d = configuration.data
            tasks["torso"].set_target(_se3(mink, goal.quat["torso"][t], target.points["torso"].world(d)))
            anchors = {role: target.points[role].world(d) for role in _ANCHOR_ROLES}
            for role, aim in _chain_aims(anchors, goal.reach, t).items():
                tasks[role].set_target(_se3(mink, goal.quat[role][t] if role in goal.quat else None, aim))
            problem = [*tasks.values(), smooth, default]
            # collision and speed constraints can contradict: drop the speed limit first, then the collisions
            velocity, dropped = _solve(mink, configuration, problem, clip.dt / steps, (limits, hard + apart, hard))
            relaxed_now |= dropped
            configuration.integrate_inplace(velocity, clip.dt / steps)
        if apart:
            # the linearised constraint can still let a fast limb end a frame inside another: iterate on, with the
            # last targets and without the speed limit, until no guarded pair is deeper than PENETRATION_TOLERANCE
            extra, depth = 0, apart[0].deepest(configuration.data)
            while depth > PENETRATION_TOLERANCE and extra < SEPARATION_ITERATIONS:
                velocity, dropped = _solve(mink, configuration, problem, clip.dt / steps, (hard + apart, hard))
                relaxed_now |= dropped
                configuration.integrate_inplace(velocity, clip.dt / steps)
                extra, depth = extra + 1, apart[0].deepest(configuration.data)
            separated += extra > 0
            penetrating += depth > PENETRATION_TOLERANCE
        relaxed += relaxed_now
        out[t] = configuration.q
    solved = _clip(robot, clip, out)
    grounded = _ground(robot, solved, goal.foot_height)
    return Retargeted(clip=grounded, keypoint_error=_errors(target, solved, goal),
                      ground_shift=grounded.root_pos[:, 2] - solved.root_pos[:, 2],
                      scale=target.leg_length / source.leg_length, relaxed_frames=relaxed,
                      separated_frames=separated, penetrating_frames=penetrating)


def _solve(mink, configuration, problem: list, dt: float, attempts: tuple[list, ...]) -> tuple[np.ndarray, bool]:
    """mink's QP velocity under the first set of limits in `attempts` that has a solution, and whether any set
    before it had to be given up (the last set's failure raises)."""
    for i, limits in enumerate(attempts):
        try:
            return mink.solve_ik(configuration, problem, dt, "daqp", damping=DAMPING, limits=limits), i > 0
        except mink.NoSolutionFound:
            if i == len(attempts) - 1:
                raise
    raise AssertionError("unreachable")


def _separating_limit(mink, model: mujoco.MjModel, pairs: list[tuple[list[int], list[int]]],
                      default_qpos: np.ndarray):
    """mink's collision-avoidance limit with its bound corrected and made to push apart as well as hold.

    Per guarded pair at distance d (within CLEARANCE_DETECTION), the QP's step Δq must satisfy
    n·J·Δq ≥ −gain·(d − c): the pair may close at most `gain` of its gap to c per iteration, and one closer
    than c (or inside the other) must open by that fraction. mink 1.3.0 divides this bound by the step's dt,
    but its QP variable is Δq, not a velocity, so at 90 iterations a second pairs could close 90 times
    faster than meant and fast arms went through the hips (2–6 cm deep in 34 of the 40 LAFAN1 clips on K1);
    below c it held a pair where it was, so an arm once inside the trunk stayed there.
    c is CLEARANCE, or half the pair's distance in the default pose where that is smaller (K1's hip-roll
    cylinder stands 1 cm from its trunk: a full CLEARANCE there would be infeasible)."""

    class Separating(mink.CollisionAvoidanceLimit):
        def compute_qp_inequalities(self, configuration, dt):
            constraint = super().compute_qp_inequalities(configuration, dt)
            fromto = np.empty(6)
            for row in np.flatnonzero(np.isfinite(constraint.h)):
                g1, g2 = self.geom_id_pairs[row]
                dist = mujoco.mj_geomDistance(self.model, configuration.data, g1, g2, self.collision_detection_distance,
                                              fromto)
                constraint.h[row] = self.gain * (dist - self.clearance[row]) + self.bound_relaxation
            return constraint

        def deepest(self, data: mujoco.MjData) -> float:
            """The deepest penetration (m, ≥ 0) between two guarded geoms, from MuJoCo's collision detection as
            `ufo_core.motion.plausibility` measures it."""
            mujoco.mj_collision(self.model, data)
            depth = 0.0
            for c in data.contact[:data.ncon]:
                if c.dist < -depth and (min(c.geom1, c.geom2), max(c.geom1, c.geom2)) in self.guarded:
                    depth = -c.dist
            return depth

    limit = Separating(model, pairs, minimum_distance_from_collisions=CLEARANCE,
                       collision_detection_distance=CLEARANCE_DETECTION)
    d = mujoco.MjData(model)
    d.qpos[:] = default_qpos
    mujoco.mj_kinematics(model, d)
    fromto = np.empty(6)
    rest = np.array([mujoco.mj_geomDistance(model, d, g1, g2, CLEARANCE_DETECTION, fromto)
                     for g1, g2 in limit.geom_id_pairs])
    limit.clearance = np.clip(0.5 * rest, 0.0, CLEARANCE)
    limit.guarded = {(min(g1, g2), max(g1, g2)) for g1, g2 in limit.geom_id_pairs}
    return limit


def _collision_pairs(target: Skeleton) -> list[tuple[list[int], list[int]]]:
    """Geom groups kept apart: each arm against the trunk, both legs, the other arm and a head on neck joints
    (K1: a fist against the head in fights), the left leg against the right, and each leg against the trunk."""
    m = target.robot.model
    colliders = [g for g in range(m.ngeom) if (m.geom_contype[g] or m.geom_conaffinity[g]) and m.geom_bodyid[g]]

    def below(limb: int) -> list[int]:
        return [g for g in colliders if _descends(m, int(m.geom_bodyid[g]), limb)]

    p = target.points
    arms = {side: below(limb_root(m, p[f"{side}_hand"].body, p[f"{other}_hand"].body))
            for side, other in (("left", "right"), ("right", "left"))}
    legs = {side: below(limb_root(m, p[f"{side}_foot"].body, p[f"{other}_foot"].body))
            for side, other in (("left", "right"), ("right", "left"))}
    # a head with a body of its own moves with the neck joints; one fixed to the torso (G1, H1) is the torso
    carried = _descends(m, p["left_shoulder"].body, p["head"].body)
    head = [] if carried else below(p["head"].body)
    body = [g for g in colliders if g not in arms["left"] + arms["right"] + head]
    trunk = [g for g in body if g not in legs["left"] + legs["right"]]
    pairs = [(arms["left"], body), (arms["right"], body), (arms["left"], arms["right"]), (legs["left"], legs["right"]),
             (legs["left"], trunk), (legs["right"], trunk)]
    return pairs + ([(arms["left"], head), (arms["right"], head)] if head else [])


def _descends(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body and body != ancestor:
        body = int(m.body_parentid[body])
    return body == ancestor


def _se3(mink, quat: np.ndarray | None, pos: np.ndarray):
    rotation = mink.SO3(np.asarray(quat)) if quat is not None else mink.SO3.identity()
    return mink.SE3.from_rotation_and_translation(rotation, np.asarray(pos))


def _chain_aims(anchors: dict[str, np.ndarray], reach: dict[str, np.ndarray], t: int | slice
                ) -> dict[str, np.ndarray]:
    """Absolute targets of the keypoints placed by direction: the target's own torso, hips and shoulders plus
    the scaled source directions; a hand hangs from its elbow's target, not from where the elbow is now."""
    aims = {"head": anchors["torso"] + reach["head"][t]}
    for side in ("left", "right"):
        aims[f"{side}_knee"] = anchors[f"{side}_hip"] + reach[f"{side}_knee"][t]
        aims[f"{side}_elbow"] = anchors[f"{side}_shoulder"] + reach[f"{side}_elbow"][t]
        aims[f"{side}_hand"] = aims[f"{side}_elbow"] + reach[f"{side}_hand"][t]
    return aims


def _site_model(target: Skeleton) -> tuple[mujoco.MjModel, dict[str, str]]:
    """The target model with a site at every tracked keypoint (mink's frame tasks act on sites) and the
    spec's joint limits as the joint ranges (ConfigurationLimit reads the model's ranges). Sites change no
    kinematics: qpos of this model and of the robot's agree."""
    robot = target.robot
    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    names = {}
    for role in TRACKED:
        point = target.points[role]
        names[role] = f"ufo_retarget_{role}"
        spec.body(robot.model.body(point.body).name).add_site(name=names[role], pos=point.offset)
    for joint, (lo, hi) in zip(robot.spec.joints, robot.joint_limits, strict=True):
        spec.joint(joint.name).range = [lo, hi]
        spec.joint(joint.name).limited = mujoco.mjtLimited.mjLIMITED_TRUE
    model = spec.compile()
    if model.nq != robot.model.nq:
        raise ConfigError(f"robot '{robot.spec.name}': recompiling {robot.mjcf_path} gave nq {model.nq}, the "
                          f"loaded model has {robot.model.nq}", field="mjcf")
    return model, names


def _clip(robot: RobotModel, clip: MotionClip, qpos: np.ndarray) -> MotionClip:
    free = robot.model.jnt_qposadr[robot.free_joint_id]
    return MotionClip(name=clip.name, source=clip.source, fps=clip.fps, root_pos=qpos[:, free:free + 3].copy(),
                      root_quat=rotations.make_continuous(rotations.normalize(qpos[:, free + 3:free + 7])),
                      joint_pos=qpos[:, robot.qpos_addr].copy())


def _ground(robot: RobotModel, clip: MotionClip, foot_height: np.ndarray) -> MotionClip:
    """The clip with the root shifted vertically per frame so the lowest foot point is at `foot_height`."""
    root_pos = clip.root_pos.copy()
    root_pos[:, 2] += foot_height - forward_kinematics(robot, clip).lowest_foot_z
    return MotionClip(name=clip.name, source=clip.source, fps=clip.fps, root_pos=root_pos,
                      root_quat=clip.root_quat, joint_pos=clip.joint_pos)


def _errors(target: Skeleton, clip: MotionClip, goal: Targets) -> dict[str, np.ndarray]:
    """Distance (m) of every tracked keypoint but the torso (oriented only) from its target, per frame; the
    direction-placed targets are completed from the solved torso, hips and shoulders, as the solver does."""
    pos, _ = target.trajectories(clip)
    aims = {**goal.pos, **_chain_aims(pos, goal.reach, slice(None))}
    return {role: np.linalg.norm(pos[role] - aims[role], axis=1) for role in TRACKED if role != "torso"}
