"""Observation terms, computed in torch from simulator state or from reference motion frames.

Layout (G1 dims in brackets):
- `state` [64]: joint positions relative to the (offset) default pose, joint velocities, gravity in the root
  frame, 0.25 × root angular velocity in the root frame.
- `last_action` [29]: the processed action ã of the previous step.
- `history_actor` [H·(2n + n + 3 + 3) = 372]: for each key in sorted order (actions, base_ang_vel, dof_pos,
  dof_vel, projected_gravity), the H most recent previous values, newest first.
- `privileged_state` [1 + 3(B−1) + 12B = 463 for B = 31 bodies]: root height, body positions relative to the
  root in the heading frame (root excluded), body orientations as two rotated axes (x and z, "tangent and
  normal") in the heading frame, body linear and angular velocities in the heading frame.
The heading frame is the root's yaw-only frame, so privileged observations do not depend on where the robot
faces or stands.
"""

from __future__ import annotations

import torch

from ufo_core.env import quat

ANG_VEL_SCALE = 0.25
HISTORY_KEYS = ("actions", "base_ang_vel", "dof_pos", "dof_vel", "projected_gravity")


def projected_gravity(root_quat: torch.Tensor) -> torch.Tensor:
    # made on the device: a host-built constant would be copied there on every call, and that copy makes the host
    # wait for the GPU (the expert draw of every learner update computes this; benchmarks/sync_points.py)
    down = torch.zeros(*root_quat.shape[:-1], 3, dtype=root_quat.dtype, device=root_quat.device)
    down[..., 2] = -1.0  # gravity, along the world's -z
    return quat.rotate_inverse(root_quat, down)


def proprio_terms(dof_pos_rel: torch.Tensor, dof_vel: torch.Tensor, root_quat: torch.Tensor,
                  root_ang_vel_local: torch.Tensor) -> dict[str, torch.Tensor]:
    """The unscaled proprioceptive terms (noise is added to these, then scales)."""
    return {"dof_pos": dof_pos_rel, "dof_vel": dof_vel, "projected_gravity": projected_gravity(root_quat),
            "base_ang_vel": root_ang_vel_local}


def state_vector(terms: dict[str, torch.Tensor]) -> torch.Tensor:
    return torch.cat([terms["dof_pos"], terms["dof_vel"], terms["projected_gravity"],
                      ANG_VEL_SCALE * terms["base_ang_vel"]], dim=-1)


def privileged_state(body_pos: torch.Tensor, body_quat: torch.Tensor, body_lin_vel: torch.Tensor,
                     body_ang_vel: torch.Tensor) -> torch.Tensor:
    """(…, 1 + 15B − 3) from world-frame body arrays (…, B, ·) whose body 0 is the root."""
    root_pos, root_quat = body_pos[..., 0, :], body_quat[..., 0, :]
    heading_inv = quat.about_z(-quat.yaw(root_quat))[..., None, :]
    nb = body_pos.shape[-2]
    h = heading_inv.expand(*body_pos.shape[:-1], 4)
    local_pos = quat.rotate(h[..., 1:, :], body_pos[..., 1:, :] - root_pos[..., None, :])
    local_quat = quat.multiply(h, body_quat)
    axes = torch.eye(3, dtype=body_pos.dtype, device=body_pos.device)
    tangent = quat.rotate(local_quat, axes[0].expand(*local_quat.shape[:-1], 3))
    normal = quat.rotate(local_quat, axes[2].expand(*local_quat.shape[:-1], 3))
    lead = body_pos.shape[:-2]
    return torch.cat([root_pos[..., 2:3],
                      local_pos.reshape(*lead, 3 * (nb - 1)),
                      torch.cat([tangent, normal], dim=-1).reshape(*lead, 6 * nb),
                      quat.rotate(h, body_lin_vel).reshape(*lead, 3 * nb),
                      quat.rotate(h, body_ang_vel).reshape(*lead, 3 * nb)], dim=-1)


def privileged_dim(num_bodies: int) -> int:
    return 1 + 3 * (num_bodies - 1) + 12 * num_bodies


def observation_dims(num_joints: int, history_length: int, num_bodies: int) -> dict[str, int]:
    """The width of each observation key (module docstring), from the robot's sizes alone: what an agent's
    networks are built for, known without building the environment (`ufo export`)."""
    n = num_joints
    return {"state": 2 * n + 6, "last_action": n, "history_actor": history_length * (3 * n + 6),
            "privileged_state": privileged_dim(num_bodies)}


def extend_bodies(body_pos: torch.Tensor, body_quat: torch.Tensor, body_lin_vel: torch.Tensor,
                  body_ang_vel: torch.Tensor, parents: torch.Tensor, offsets: torch.Tensor):
    """Append extended bodies (a parent plus a fixed offset in its frame) as rigidly attached points:
    same orientation and angular velocity as the parent, velocity v + ω × (R·offset)."""
    if parents.numel() == 0:
        return body_pos, body_quat, body_lin_vel, body_ang_vel
    pq, pw = body_quat[..., parents, :], body_ang_vel[..., parents, :]
    arm = quat.rotate(pq, offsets.to(body_pos).expand(*pq.shape[:-1], 3))
    return (torch.cat([body_pos, body_pos[..., parents, :] + arm], dim=-2),
            torch.cat([body_quat, pq], dim=-2),
            torch.cat([body_lin_vel, body_lin_vel[..., parents, :] + torch.cross(pw, arm, dim=-1)], dim=-2),
            torch.cat([body_ang_vel, pw], dim=-2))
