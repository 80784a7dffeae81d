"""Motion frames as flat tensors on the env device: reset states and reference observations.

All training clips of a MotionLibrary (already at the control rate) are concatenated, with per-clip start
offsets and lengths, so a batch of (clip, frame) draws is one gather.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from ufo_core import rotations
from ufo_core.env import observations as ob
from ufo_core.env import quat
from ufo_core.motion.library import LibraryClip


@dataclass
class MotionStates:
    start: torch.Tensor  # (C,) first flat index of each clip
    length: torch.Tensor  # (C,)
    root_pos: torch.Tensor  # (F, 3)
    root_quat: torch.Tensor  # (F, 4)
    root_lin_vel: torch.Tensor  # (F, 3) world
    root_ang_vel: torch.Tensor  # (F, 3) world
    joint_pos: torch.Tensor  # (F, n)
    joint_vel: torch.Tensor  # (F, n)
    body_pos: torch.Tensor  # (F, B, 3) model + extended bodies
    body_quat: torch.Tensor  # (F, B, 4)
    body_lin_vel: torch.Tensor  # (F, B, 3)
    body_ang_vel: torch.Tensor  # (F, B, 3)

    @classmethod
    def from_clips(cls, clips: list[LibraryClip], device: torch.device) -> MotionStates:
        if not clips:
            raise ValueError("no motion clips to build reset states from")
        parts: dict[str, list[np.ndarray]] = {k: [] for k in cls.__dataclass_fields__ if k not in ("start", "length")}
        for c in clips:
            clip, bodies = c.clip, c.data.bodies
            parts["root_pos"].append(clip.root_pos)
            parts["root_quat"].append(clip.root_quat)
            parts["root_lin_vel"].append(clip.root_lin_vel())
            parts["root_ang_vel"].append(clip.root_ang_vel())
            parts["joint_pos"].append(clip.joint_pos)
            parts["joint_vel"].append(clip.joint_vel())
            pos, q = bodies.pos.astype(np.float64), rotations.normalize(bodies.quat.astype(np.float64))
            parts["body_pos"].append(pos)
            parts["body_quat"].append(q)
            parts["body_lin_vel"].append(np.gradient(pos, clip.dt, axis=0))
            parts["body_ang_vel"].append(np.stack([rotations.angular_velocity(q[:, b], clip.dt)
                                                   for b in range(q.shape[1])], axis=1))
        lengths = np.array([c.clip.num_frames for c in clips])
        tensors = {k: torch.as_tensor(np.concatenate(v), dtype=torch.float32, device=device) for k, v in parts.items()}
        return cls(start=torch.as_tensor(np.concatenate([[0], np.cumsum(lengths)[:-1]]), device=device),
                   length=torch.as_tensor(lengths, device=device), **tensors)

    def flat_index(self, clip_ids: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        return self.start[clip_ids] + frames.clamp(max=self.length[clip_ids] - 1)

    def to(self, device: torch.device) -> MotionStates:
        """A copy on `device`: the learner keeps one when the simulator runs elsewhere, so that expert batches
        are gathered where they are used, without a host round trip per update."""
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def observations(self, flat_index: torch.Tensor, default_pos: torch.Tensor, *,
                     still: bool = False) -> dict[str, torch.Tensor]:
        """Observations of frames in the env layout (no noise, no history, last_action 0, joint positions
        relative to `default_pos`, the nominal default pose). `still` zeroes every velocity: a goal pose is a
        state to hold, not one passing through (the reference's goals too)."""
        f, speed = flat_index, 0.0 if still else 1.0
        terms = ob.proprio_terms(self.joint_pos[f] - default_pos, speed * self.joint_vel[f], self.root_quat[f],
                                 speed * quat.rotate_inverse(self.root_quat[f], self.root_ang_vel[f]))
        return {"state": ob.state_vector(terms),
                "last_action": torch.zeros(f.numel(), default_pos.shape[-1], device=f.device),
                "privileged_state": ob.privileged_state(self.body_pos[f], self.body_quat[f],
                                                        speed * self.body_lin_vel[f], speed * self.body_ang_vel[f])}
