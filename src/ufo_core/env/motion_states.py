"""Motion frames as flat tensors on the env device: reset states and reference observations.

All training clips of a MotionLibrary (already at the control rate) are concatenated, with per-clip start
offsets and lengths, so a batch of (clip, frame) draws is one gather. The clips' 10 s windows
(`ufo_core.motion.windows`), which the sampler's ids index, are kept beside them. Velocities are the import's
(`ImportedClip.velocities`: differentiated at the source rate, body and root ones smoothed).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from ufo_core import rotations
from ufo_core.env import observations as ob
from ufo_core.env import quat
from ufo_core.motion.library import LibraryClip, MotionLibrary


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
    window_clip: torch.Tensor  # (W,) clip of each 10 s window (the sampler's ids index windows)
    window_start: torch.Tensor  # (W,) its first frame in the clip
    window_length: torch.Tensor  # (W,) its frames

    @classmethod
    def from_clips(cls, clips: list[LibraryClip], device: torch.device) -> MotionStates:
        if not clips:
            raise ValueError("no motion clips to build reset states from")
        per_frame = [k for k in cls.__dataclass_fields__ if k not in ("start", "length") and not k.startswith("window")]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in per_frame}
        for c in clips:
            clip, bodies, vel = c.clip, c.data.bodies, c.data.velocities
            parts["root_pos"].append(clip.root_pos)
            parts["root_quat"].append(clip.root_quat)
            parts["root_lin_vel"].append(vel.root_lin)
            parts["root_ang_vel"].append(vel.root_ang)
            parts["joint_pos"].append(clip.joint_pos)
            parts["joint_vel"].append(vel.joint)
            parts["body_pos"].append(bodies.pos)
            parts["body_quat"].append(rotations.normalize(bodies.quat.astype(np.float64)))
            parts["body_lin_vel"].append(vel.body_lin)
            parts["body_ang_vel"].append(vel.body_ang)
        lengths = np.array([c.clip.num_frames for c in clips])
        tensors = {k: torch.as_tensor(np.concatenate(v), dtype=torch.float32, device=device) for k, v in parts.items()}
        win = MotionLibrary.windows(clips)
        return cls(start=torch.as_tensor(np.concatenate([[0], np.cumsum(lengths)[:-1]]), device=device),
                   length=torch.as_tensor(lengths, device=device), **tensors,
                   window_clip=torch.as_tensor(win.clip, device=device),
                   window_start=torch.as_tensor(win.start, device=device),
                   window_length=torch.as_tensor(win.length, device=device))

    def flat_index(self, clip_ids: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        return self.start[clip_ids] + frames.clamp(max=self.length[clip_ids] - 1)

    def window_frames(self, window_ids: torch.Tensor, u: torch.Tensor, span: int = 1
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """(clip ids, frames in the clip): a frame per window, uniform inside it for u ∈ [0, 1), among the
        window's frames from which `span` consecutive frames stay inside it (its first frame when the window
        is shorter than `span`)."""
        room = (self.window_length[window_ids] - span + 1).clamp(min=1)
        frames = self.window_start[window_ids] + (u * room).long().clamp(max=room - 1)
        return self.window_clip[window_ids], frames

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
