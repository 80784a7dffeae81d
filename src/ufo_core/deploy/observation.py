"""The exported networks' observations, computed in numpy from the contract's layout: the torch-free twin of
`ufo_core.env.observations` (a test checks the two agree on the training environment's own states).

Nothing here knows G1's widths: each observation key is assembled from the contract's segments (term, size,
frames, scale), so an export with another layout or history length is served without code changes.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ufo_core.deploy.contract import Contract

_DOWN = np.array([0.0, 0.0, -1.0])
_HISTORY_TERMS = ("actions", "base_ang_vel", "dof_pos", "dof_vel", "projected_gravity")


# ---------------------------------------------------------------------------------------------- quaternions (w,x,y,z)
def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return quat_rotate(np.concatenate([q[..., :1], -q[..., 1:]], axis=-1), v)


def heading_inverse(q: np.ndarray) -> np.ndarray:
    """The quaternion undoing the yaw of `q`: world → heading frame."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    half = -0.5 * np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


# ---------------------------------------------------------------------------------------------- terms
def proprio_terms(dof_pos_rel: np.ndarray, dof_vel: np.ndarray, root_quat: np.ndarray,
                  base_ang_vel: np.ndarray) -> dict[str, np.ndarray]:
    """The unscaled proprioceptive terms; `base_ang_vel` is in the root frame (a gyro's reading)."""
    return {"dof_pos": dof_pos_rel, "dof_vel": dof_vel,
            "projected_gravity": quat_rotate_inverse(root_quat, np.broadcast_to(_DOWN, (*root_quat.shape[:-1], 3))),
            "base_ang_vel": base_ang_vel}


def body_terms(body_pos: np.ndarray, body_quat: np.ndarray, body_lin_vel: np.ndarray,
               body_ang_vel: np.ndarray) -> dict[str, np.ndarray]:
    """The privileged terms from world-frame body arrays (B, ·), body 0 the root."""
    h = np.broadcast_to(heading_inverse(body_quat[0]), body_quat.shape)
    local_quat = quat_multiply(h, body_quat)
    tangent = quat_rotate(local_quat, np.broadcast_to([1.0, 0.0, 0.0], body_pos.shape))
    normal = quat_rotate(local_quat, np.broadcast_to([0.0, 0.0, 1.0], body_pos.shape))
    return {"root_height": body_pos[0, 2:3],
            "body_pos": quat_rotate(h[1:], body_pos[1:] - body_pos[0]).ravel(),
            "body_axes": np.concatenate([tangent, normal], axis=-1).ravel(),
            "body_lin_vel": quat_rotate(h, body_lin_vel).ravel(),
            "body_ang_vel": quat_rotate(h, body_ang_vel).ravel()}


class ObservationBuilder:
    """Builds every observation key of the contract from terms, keeping the history like the training
    environment: each call's current frame enters the history after the observation is taken."""

    def __init__(self, contract: Contract):
        self.contract = contract
        self.default_pos = np.asarray(contract.robot.default_pos)
        self.history_length = contract.observations.history_length
        n = len(self.default_pos)
        widths = {"actions": n, "base_ang_vel": 3, "dof_pos": n, "dof_vel": n, "projected_gravity": 3}
        self.history = {k: np.zeros((self.history_length, widths[k])) for k in _HISTORY_TERMS}
        self.last_action = np.zeros(n)

    def reset(self) -> None:
        for buf in self.history.values():
            buf[:] = 0.0
        self.last_action[:] = 0.0

    def robot(self, joint_pos: np.ndarray, joint_vel: np.ndarray, root_quat: np.ndarray,
              base_ang_vel: np.ndarray, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
        """The observation keys `keys` of the robot's state, then the history step."""
        terms = proprio_terms(joint_pos - self.default_pos, joint_vel, root_quat, base_ang_vel)
        terms["actions"] = self.last_action.copy()
        obs = {k: self.assemble(k, terms) for k in keys}
        if self.history_length:
            for k, buf in self.history.items():
                buf[1:] = buf[:-1].copy()
                buf[0] = terms[k]
        return obs

    def set_action(self, processed: np.ndarray) -> None:
        """The processed action ã just sent: the next observation's `last_action`."""
        self.last_action = np.asarray(processed, dtype=np.float64).copy()

    def assemble(self, key: str, terms: Mapping[str, np.ndarray]) -> np.ndarray:
        parts = []
        for s in self.contract.observations.keys[key].segments:
            if key.startswith("history"):  # the contract's history keys: previous steps' terms
                parts.append(s.scale * self.history[s.term][: s.frames].ravel())
            else:
                parts.append(s.scale * np.asarray(terms[s.term]).ravel())
        return np.concatenate(parts) if parts else np.zeros(0)


def reference_observation(contract: Contract, key: str, joint_pos: np.ndarray, joint_vel: np.ndarray,
                          root_quat: np.ndarray, base_ang_vel: np.ndarray,
                          bodies: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Observation key `key` of a reference frame (a target state, no history, last_action 0), as the
    training environment's `reference_observations`: what the encoder turns into z."""
    n = len(contract.robot.default_pos)
    terms = proprio_terms(joint_pos - np.asarray(contract.robot.default_pos), joint_vel, root_quat, base_ang_vel)
    terms |= body_terms(*bodies)
    terms["actions"] = np.zeros(n)
    return np.concatenate([s.scale * np.asarray(terms[s.term]).ravel()
                           for s in contract.observations.keys[key].segments])
