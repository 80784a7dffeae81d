"""Auxiliary per-step terms ("sim-to-real" penalties), raw and unweighted, for any RobotSpec.

Agents pick and weight them (e.g. an auxiliary critic); the environment only measures them. Soft limits
are the centre ± 0.95 of the half range, as in the reference. A body is "in contact" when the net contact
force on it exceeds 1 N (its norm: the force is frame-free, and on flat ground its normal part dominates).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ufo_core.env import quat

SOFT_LIMIT = 0.95
CONTACT_THRESHOLD_N = 1.0
TERMS = ("torques", "action_rate", "limits_dof_pos", "limits_dof_vel", "limits_torque", "undesired_contact",
         "ankle_roll", "feet_ori", "slippage", "feet_heading_alignment")


@dataclass(frozen=True)
class AuxIndices:
    """Robot-specific indices and limits, as tensors on the env device."""

    soft_lower: torch.Tensor  # (n,)
    soft_upper: torch.Tensor
    velocity_limit: torch.Tensor
    effort_limit: torch.Tensor
    ankle_roll: torch.Tensor  # indices into the control joints
    feet_bodies: torch.Tensor  # indices into body arrays (left, right)
    feet_sensors: torch.Tensor  # indices into contact_force (left, right)
    undesired_sensors: torch.Tensor  # indices into contact_force


def soft_limits(limits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    centre, half = limits.mean(dim=-1), 0.5 * (limits[:, 1] - limits[:, 0])
    return centre - SOFT_LIMIT * half, centre + SOFT_LIMIT * half


AUX_NAMES = ("torques", "action_rate", "limits_dof_pos", "limits_dof_vel", "limits_torque", "undesired_contact",
             "ankle_roll", "feet_ori", "slippage", "feet_heading_alignment")


def auxiliary_terms(idx: AuxIndices, *, dof_pos: torch.Tensor, dof_vel: torch.Tensor, torque: torch.Tensor,
                    action: torch.Tensor, last_action: torch.Tensor, body_quat: torch.Tensor,
                    body_lin_vel: torch.Tensor, contact_force: torch.Tensor) -> dict[str, torch.Tensor]:
    force = contact_force.norm(dim=-1)
    feet_contact = (force[:, idx.feet_sensors] > CONTACT_THRESHOLD_N).float()
    feet_quat = body_quat[:, idx.feet_bodies]
    down = torch.tensor([0.0, 0.0, -1.0], device=body_quat.device).expand(*feet_quat.shape[:-1], 3)
    gravity_in_foot = quat.rotate_inverse(feet_quat, down)
    root_yaw = quat.yaw(body_quat[:, 0])[:, None]
    zeros = torch.zeros(dof_pos.shape[0], device=dof_pos.device)
    undesired = (force[:, idx.undesired_sensors] > CONTACT_THRESHOLD_N).any(dim=-1).float() \
        if idx.undesired_sensors.numel() else zeros
    return {
        "torques": (torque ** 2).sum(-1),
        "action_rate": ((last_action - action) ** 2).sum(-1),
        "limits_dof_pos": ((idx.soft_lower - dof_pos).clamp(min=0) + (dof_pos - idx.soft_upper).clamp(min=0)).sum(-1),
        "limits_dof_vel": (dof_vel.abs() - SOFT_LIMIT * idx.velocity_limit).clamp(0.0, 1.0).sum(-1),
        "limits_torque": (torque.abs() - SOFT_LIMIT * idx.effort_limit).clamp(min=0).sum(-1),
        "undesired_contact": undesired,
        "ankle_roll": (dof_pos[:, idx.ankle_roll] ** 2).sum(-1) if idx.ankle_roll.numel() else zeros,
        "feet_ori": (gravity_in_foot[..., :2].norm(dim=-1) * feet_contact).sum(-1),
        "slippage": (body_lin_vel[:, idx.feet_bodies].norm(dim=-1) * feet_contact).sum(-1),
        "feet_heading_alignment": quat.wrap_angle(quat.yaw(feet_quat) - root_yaw).abs().sum(-1),
    }
