"""Forward kinematics of motion clips on a robot model (MuJoCo `mj_kinematics`, frame by frame).

Gives world positions and orientations of every body (model bodies, then extended bodies), and the lowest
point of the feet's collision geometry, which tells whether a clip's feet touch the ground.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip
from ufo_core.robot.model import RobotModel


@dataclass(frozen=True)
class BodyTrajectory:
    """Per-frame world poses of `RobotModel.body_names`: pos (T, B, 3), quat (T, B, 4) w, x, y, z, and the
    lowest point of each foot's collision geometry (T, 2: left, right)."""

    pos: np.ndarray
    quat: np.ndarray
    foot_z: np.ndarray

    @property
    def lowest_foot_z(self) -> np.ndarray:
        """(T,) lowest point of either foot: ≈ 0 whenever a foot is on the ground."""
        return self.foot_z.min(axis=1)


def clip_qpos(robot: RobotModel, clip: MotionClip) -> np.ndarray:
    """(T, nq) generalised positions: free root from the clip, control joints in place, others at qpos0."""
    qpos = np.tile(robot.model.qpos0, (clip.num_frames, 1))
    free_adr = robot.model.jnt_qposadr[robot.free_joint_id]
    qpos[:, free_adr:free_adr + 3] = clip.root_pos
    qpos[:, free_adr + 3:free_adr + 7] = clip.root_quat
    qpos[:, robot.qpos_addr] = clip.joint_pos
    return qpos


def forward_kinematics(robot: RobotModel, clip: MotionClip) -> BodyTrajectory:
    """Body poses for every frame of a clip (≈50 k frames/s for G1 on one core; threads did not help, the
    per-frame Python work holds the GIL)."""
    qpos = clip_qpos(robot, clip)
    m = robot.model
    left, right = foot_geoms(robot, "left_foot"), foot_geoms(robot, "right_foot")
    feet = np.concatenate([left, right])
    pos = np.empty((clip.num_frames, m.nbody - 1, 3))
    quat = np.empty((clip.num_frames, m.nbody - 1, 4))
    geom_pos = np.empty((clip.num_frames, len(feet), 3))
    geom_mat = np.empty((clip.num_frames, len(feet), 9))

    d = mujoco.MjData(m)
    for t in range(clip.num_frames):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        pos[t] = d.xpos[1:]
        quat[t] = d.xquat[1:]
        geom_pos[t] = d.geom_xpos[feet]
        geom_mat[t] = d.geom_xmat[feet]
    geom_mat = geom_mat.reshape(-1, len(feet), 3, 3)
    split = len(left)
    low = lowest_world_z(m, feet, geom_pos, geom_mat)  # fmin: geoms without a lowest point (NaN) do not count
    foot_z = np.stack([np.fmin.reduce(low[:, :split], axis=1), np.fmin.reduce(low[:, split:], axis=1)], axis=1)
    ext_pos, ext_quat = _extended(robot, pos, quat)
    return BodyTrajectory(pos=np.concatenate([pos, ext_pos], axis=1), quat=np.concatenate([quat, ext_quat], axis=1),
                          foot_z=foot_z)


def foot_geoms(robot: RobotModel, role: str) -> np.ndarray:
    """Collision geoms of a foot body (`role` "left_foot" or "right_foot"; an extended foot uses its parent)."""
    m = robot.model
    name = getattr(robot.spec.key_bodies, role)
    ext = robot.spec.extended(name)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ext.parent if ext else name)
    return np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] == body
                     and (m.geom_contype[g] or m.geom_conaffinity[g])], dtype=int)


def lowest_local_points(m: mujoco.MjModel, geoms: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """(..., G, 3): the lowest point of each geom's surface (in world z) in the geom's own frame, for geom
    orientations `xmat` (..., G, 3, 3); NaN for geom types without a lowest point (planes, height fields).
    Where a whole edge or face is lowest (a level box), its centre."""
    out = np.full(xmat.shape[:-1], np.nan)
    for k, g in enumerate(geoms):
        up = xmat[..., k, 2, :]  # the world z axis in the geom's frame
        s, kind = m.geom_size[g], mujoco.mjtGeom(int(m.geom_type[g]))
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            local = -s[0] * up
        elif kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
            local = np.zeros_like(up)
            local[..., 2] = -np.sign(up[..., 2]) * s[1]
            if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                local -= s[0] * up
            else:
                flat = up.copy()
                flat[..., 2] = 0.0
                norm = np.linalg.norm(flat, axis=-1, keepdims=True)
                local -= s[0] * np.where(norm > 1e-9, flat / np.maximum(norm, 1e-12), 0.0)
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            local = -np.sign(up) * s
        elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            stretched = up * s**2
            local = -stretched / np.linalg.norm(up * s, axis=-1, keepdims=True)
        elif kind == mujoco.mjtGeom.mjGEOM_MESH:
            start, count = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
            verts = m.mesh_vert[start:start + count]
            local = verts[np.argmin(up @ verts.T, axis=-1)]
        else:
            continue
        out[..., k, :] = local
    return out


def lowest_world_z(m: mujoco.MjModel, geoms: np.ndarray, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """(..., G): the world height of each geom's lowest surface point, for geom centres `xpos` (..., G, 3) and
    orientations `xmat` (..., G, 3, 3); NaN where `lowest_local_points` has none."""
    return xpos[..., 2] + np.einsum("...gj,...gj->...g", xmat[..., 2, :], lowest_local_points(m, geoms, xmat))


def _extended(robot: RobotModel, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    exts = robot.spec.extended_bodies
    if not exts:
        return pos[:, :0], quat[:, :0]
    parents = [robot.body_index(e.parent) for e in exts]
    offsets = np.array([e.offset for e in exts])
    parent_quat = quat[:, parents]
    return pos[:, parents] + rotations.rotate(parent_quat, np.broadcast_to(offsets, (*parent_quat.shape[:-1], 3))), \
        parent_quat.copy()


def limb_root(m: mujoco.MjModel, end: int, other_end: int) -> int:
    """First body of `end`'s own chain: the child, towards `end`, of the last body it shares with
    `other_end` (the hip for a foot, the shoulder for a hand)."""
    shared = {other_end}
    body = other_end
    while body:
        body = int(m.body_parentid[body])
        shared.add(body)
    body = end
    while int(m.body_parentid[body]) not in shared:
        body = int(m.body_parentid[body])
    return body
