"""TaskState: the robot-agnostic physical quantities that reward functions are written against.

A reward such as "walk forward" or "raise the left hand above the head" should not need joint orders, qpos
layouts or which MJCF body is the head. It reads the root's pose and velocity, the key bodies by role
(`RobotSpec.key_bodies`, extended bodies included), the whole-body centre of mass, and the robot's standing
height, which gives its size. The live simulator (`from_env`) and motion-library frames (`from_motion`)
produce the same TaskState, so one reward scores both rollouts and expert frames.

Conventions: world frame with z up; quaternions (w, x, y, z); **every velocity is world-frame**; linear
velocities are taken at the body origins (the centre of mass for `com_lin_vel`). The key bodies' frames have
x forward and z up in the default standing pose (the MuJoCo humanoid convention, which the environment's
heading frame assumes as well).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import torch

from ufo_core.env import observations as ob
from ufo_core.env import quat
from ufo_core.robot.spec import KeyBodies

if TYPE_CHECKING:
    from ufo_core.env.humanoid import HumanoidEnv

#: The key-body roles every TaskState carries, in RobotSpec.key_bodies order.
ROLES: tuple[str, ...] = tuple(KeyBodies.model_fields)


@dataclass(frozen=True, eq=False)
class TaskState:
    """A batch of N states of one robot, every tensor on one device (float32)."""

    root_pos: torch.Tensor  # (N, 3)
    root_quat: torch.Tensor  # (N, 4)
    root_lin_vel: torch.Tensor  # (N, 3)
    root_ang_vel: torch.Tensor  # (N, 3)
    joint_pos: torch.Tensor  # (N, n) control order
    joint_vel: torch.Tensor  # (N, n)
    bodies: dict[str, torch.Tensor]  # role -> (N, 3) world position
    body_quat: dict[str, torch.Tensor]  # role -> (N, 4) world orientation
    body_lin_vel: dict[str, torch.Tensor]  # role -> (N, 3)
    com_pos: torch.Tensor  # (N, 3) whole-body centre of mass
    com_lin_vel: torch.Tensor  # (N, 3)
    standing_height: float  # RobotSpec.standing_height: root height of the default standing pose (m)
    default_joint_pos: torch.Tensor  # (n,) the spec's nominal default pose (no randomised per-episode offset)

    def __post_init__(self) -> None:
        """Check the shapes once here, so that a hand-made state fails where it is made, not inside a reward."""
        n = self.root_pos.shape[0]
        for name, width in (("root_pos", 3), ("root_quat", 4), ("root_lin_vel", 3), ("root_ang_vel", 3),
                            ("com_pos", 3), ("com_lin_vel", 3)):
            shape = tuple(getattr(self, name).shape)
            if shape != (n, width):
                raise ValueError(f"TaskState.{name} has shape {shape}, expected ({n}, {width})")
        joints = tuple(self.default_joint_pos.shape)
        for name in ("joint_pos", "joint_vel"):
            shape = tuple(getattr(self, name).shape)
            if shape != (n, *joints):
                raise ValueError(f"TaskState.{name} has shape {shape}, expected ({n}, {joints[0]}) as "
                                 f"default_joint_pos {joints}")
        for name, width in (("bodies", 3), ("body_quat", 4), ("body_lin_vel", 3)):
            per_role = getattr(self, name)
            missing = [r for r in ROLES if r not in per_role]
            if missing:
                raise ValueError(f"TaskState.{name} lacks the roles {missing}; it needs every role of {ROLES}")
            bad = {r: tuple(v.shape) for r, v in per_role.items() if tuple(v.shape) != (n, width)}
            if bad:
                raise ValueError(f"TaskState.{name}: expected ({n}, {width}) per role, got {bad}")
        if not self.standing_height > 0:
            raise ValueError(f"TaskState.standing_height must be positive, got {self.standing_height}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def num_states(self) -> int:
        return self.root_pos.shape[0]

    @cached_property
    def heading(self) -> torch.Tensor:
        """(N,) yaw of the root's forward (x) axis, radians; ill-defined when that axis points straight up or
        down (a root pitched by ±90°)."""
        return quat.yaw(self.root_quat)

    @cached_property
    def torso_up(self) -> torch.Tensor:
        """(N, 3) the torso's z axis in the world: (0, 0, 1) when upright, horizontal when lying."""
        return self._torso_axis(2)

    @cached_property
    def torso_forward(self) -> torch.Tensor:
        """(N, 3) the torso's x axis in the world: + z when lying on the back, − z face down."""
        return self._torso_axis(0)

    def to_heading_frame(self, v: torch.Tensor) -> torch.Tensor:
        """World vectors (N, 3) in the root's heading frame (yaw only): x forward, y left, z up."""
        return quat.rotate(quat.about_z(-self.heading), v)

    def _torso_axis(self, axis: int) -> torch.Tensor:
        q = self.body_quat["torso"]
        unit = torch.zeros(3, dtype=q.dtype, device=q.device)
        unit[axis] = 1.0
        return quat.rotate(q, unit.expand(q.shape[0], 3))

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_env(cls, env: HumanoidEnv) -> TaskState:
        """The current (true, noise-free) state of every world of a live environment.

        Frames converted: MuJoCo gives a free joint's angular velocity qvel[3:6] in the *root's own frame*
        (its linear velocity qvel[0:3] is world-frame, at the root origin), so it is rotated into the world
        here; `SimState`'s body velocities are already world-frame at the body origins. Extended bodies are
        added as points rigidly attached to their parents (`observations.extend_bodies`).
        """
        s = env.backend.state()
        root_quat = s.qpos[:, 3:7]
        bodies = ob.extend_bodies(s.body_pos, s.body_quat, s.body_lin_vel, s.body_ang_vel, env.ext_parents,
                                  env.ext_offsets)
        return cls._build(env, bodies, root_pos=s.qpos[:, :3], root_quat=root_quat, root_lin_vel=s.qvel[:, :3],
                          root_ang_vel=quat.rotate(root_quat, s.qvel[:, 3:6]), joint_pos=s.qpos[:, env.qpos_addr],
                          joint_vel=s.qvel[:, env.dof_addr])

    @classmethod
    def from_motion(cls, env: HumanoidEnv, flat_index: torch.Tensor) -> TaskState:
        """Frames `flat_index` (indices into `env.motions`, as `MotionStates.flat_index` returns them) of the
        environment's motion library. Motion velocities are the library's central differences (world-frame)."""
        m = env.motions
        if m is None:
            raise ValueError("this environment has no motion library: build HumanoidEnv with a MotionLibrary to "
                             "evaluate rewards on motion frames")
        f = flat_index.to(env.device)
        return cls._build(env, (m.body_pos[f], m.body_quat[f], m.body_lin_vel[f], m.body_ang_vel[f]),
                          root_pos=m.root_pos[f], root_quat=m.root_quat[f], root_lin_vel=m.root_lin_vel[f],
                          root_ang_vel=m.root_ang_vel[f], joint_pos=m.joint_pos[f], joint_vel=m.joint_vel[f])

    @classmethod
    def _build(cls, env: HumanoidEnv, bodies: tuple[torch.Tensor, ...], **root_and_joints: torch.Tensor
               ) -> TaskState:
        """Pick the key bodies out of world-frame body arrays (model bodies, then extended bodies) and add the
        centre of mass, from the model's nominal masses (domain-randomised masses are left out, so that a pose
        scores the same in every world and in the motion library)."""
        pos, rot, lin, ang = bodies
        index = {role: env.robot.body_index(name) for role, name in env.spec.key_bodies.by_role().items()}
        model = env.sim.model
        nb = model.nbody - 1  # bodies without the world body; extended bodies carry no mass
        mass = torch.as_tensor(model.body_mass[1:], dtype=pos.dtype, device=pos.device)
        ipos = torch.as_tensor(model.body_ipos[1:], dtype=pos.dtype, device=pos.device)
        com_pos, com_vel = whole_body_com(pos[:, :nb], rot[:, :nb], lin[:, :nb], ang[:, :nb], mass, ipos)
        return cls(**root_and_joints,
                   bodies={r: pos[:, i] for r, i in index.items()},
                   body_quat={r: rot[:, i] for r, i in index.items()},
                   body_lin_vel={r: lin[:, i] for r, i in index.items()},
                   com_pos=com_pos, com_lin_vel=com_vel, standing_height=float(env.spec.standing_height),
                   default_joint_pos=env.default_pos)


def whole_body_com(pos: torch.Tensor, rot: torch.Tensor, lin: torch.Tensor, ang: torch.Tensor, mass: torch.Tensor,
                   ipos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Position and velocity (N, 3) of the centre of mass of bodies with world poses `pos`/`rot` (N, B, ·),
    origin velocities `lin`/`ang`, masses `mass` (B,) and inertial-frame offsets `ipos` (B, 3) in the body
    frames: c = Σ m_b (p_b + R_b i_b) / M, ċ = Σ m_b (v_b + ω_b × R_b i_b) / M."""
    arm = quat.rotate(rot, ipos.expand_as(pos))
    weight = (mass / mass.sum())[:, None]
    return ((pos + arm) * weight).sum(-2), ((lin + torch.cross(ang, arm, dim=-1)) * weight).sum(-2)
