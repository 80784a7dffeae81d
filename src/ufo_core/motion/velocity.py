"""Velocities of motion clips: differentiated at the clip's own (source) rate, then resampled.

Differentiating frames already interpolated to the control rate turns every source interval's straight line
into a constant slope, with a step at each source frame (for 30 → 50 Hz, a saw of one-frame jumps). So ufo
differentiates at the source rate, as the reference's motion library did, and interpolates the velocities
to the control rate linearly, at the times `resample` uses for the poses.

Which quantities are smoothed follows the reference (`torch_humanoid_batch.py`: `_compute_velocity`,
`_compute_angular_velocity`): every body's linear and angular velocity, the root's included, is smoothed
along time by a Gaussian of σ = 2 source frames (`scipy.ndimage.gaussian_filter1d`, mode "nearest",
truncated at 4 σ); joint velocities are not smoothed. Differences are central (`np.gradient`, one-sided at
the ends) for positions, joints and rotations alike; the reference took forward differences for joints and
rotations, which lead the motion by half a frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufo_core import rotations
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import BodyTrajectory
from ufo_core.motion.resample import grid
from ufo_core.motion.smoothing import SMOOTHING_SIGMA_FRAMES, smooth


@dataclass(frozen=True)
class ClipVelocities:
    """Per-frame velocities of a clip; linear ones in m/s, angular ones in rad/s, all in the world frame.
    Body arrays follow `BodyTrajectory` (model bodies, then extended bodies)."""

    root_lin: np.ndarray  # (T, 3)
    root_ang: np.ndarray  # (T, 3)
    joint: np.ndarray  # (T, n)
    body_lin: np.ndarray  # (T, B, 3)
    body_ang: np.ndarray  # (T, B, 3)

    @property
    def num_frames(self) -> int:
        return int(self.root_lin.shape[0])


def _gradient(x: np.ndarray, dt: float) -> np.ndarray:
    return np.zeros_like(x) if x.shape[0] < 2 else np.gradient(x, dt, axis=0)


def _angular(quat: np.ndarray, dt: float) -> np.ndarray:
    """(T, B, 3) world-frame angular velocities of (T, B, 4) rotations, by central differences."""
    if quat.shape[0] < 2:
        return np.zeros((*quat.shape[:-1], 3))
    q = rotations.normalize(quat.astype(np.float64))
    return np.stack([rotations.angular_velocity(q[:, b], dt) for b in range(q.shape[1])], axis=1)


def source_velocities(clip: MotionClip, bodies: BodyTrajectory, *,
                      sigma: float = SMOOTHING_SIGMA_FRAMES) -> ClipVelocities:
    """Velocities at the clip's own frames; `bodies` is the forward kinematics of those same frames."""
    dt = clip.dt
    root_ang = (rotations.angular_velocity(clip.root_quat, dt) if clip.num_frames >= 2
                else np.zeros((clip.num_frames, 3)))
    return ClipVelocities(
        root_lin=smooth(_gradient(clip.root_pos, dt), sigma), root_ang=smooth(root_ang, sigma),
        joint=_gradient(clip.joint_pos, dt),
        body_lin=smooth(_gradient(bodies.pos.astype(np.float64), dt), sigma),
        body_ang=smooth(_angular(bodies.quat, dt), sigma))


def resample_velocities(v: ClipVelocities, src_fps: float, fps: float) -> ClipVelocities:
    """Velocities at t = k / fps (the frames `resample` gives), interpolated linearly."""
    if abs(src_fps - fps) < 1e-9 or v.num_frames < 2:
        return v
    g = grid(v.num_frames, src_fps, fps)
    return ClipVelocities(root_lin=g.lerp(v.root_lin), root_ang=g.lerp(v.root_ang), joint=g.lerp(v.joint),
                          body_lin=g.lerp(v.body_lin), body_ang=g.lerp(v.body_ang))
