"""Clip velocities against analytic motion: differentiated at the source rate (30 fps), root and body ones
smoothed by a Gaussian of σ = 2 source frames (the reference's motion library), then resampled to 50 Hz.

Truth: for x(t) = A sin(ωt) sampled every dt, the central difference is exactly A ω cos(ωt) · sin(ω dt)/(ω dt),
and a normalised sampled kernel g_k (here exp(−k²/2σ²), |k| ≤ 4σ, as scipy truncates it) multiplies any
sinusoid by H = Σ g_k cos(kω dt) / Σ g_k; so away from the clip's ends the smoothed velocity at a source frame
is A ω cos(ωt) · sinc · H, and a 50 Hz frame at t = i/10 s lies on source frame 3i exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ufo_core.motion.clip import MotionClip
from ufo_core.motion.library import import_clip
from ufo_core.motion.smoothing import SMOOTHING_SIGMA_FRAMES, smooth
from ufo_core.motion.validate import measure

SRC_FPS, HZ = 30.0, 50.0
SECONDS = 6.0
FREQ = 1.5  # Hz: fast enough that smoothing at σ = 2 frames of 30 fps (H ≈ 0.74) differs from 50 fps (0.90)
OMEGA = 2 * np.pi * FREQ
EDGE = 9  # source frames within 4σ + 1 of an end see the edge padding


def kernel_gain(omega: float, dt: float, sigma: float = 2.0) -> float:
    k = np.arange(-int(4 * sigma), int(4 * sigma) + 1)
    g = np.exp(-k**2 / (2 * sigma**2))
    return float(np.sum(g * np.cos(k * omega * dt)) / g.sum())


def sinc(omega: float, dt: float) -> float:
    return float(np.sin(omega * dt) / (omega * dt))


def analytic_clip(robot, *, amp_root=0.0, amp_yaw=0.0, amp_joint=0.0) -> MotionClip:
    t = np.arange(round(SECONDS * SRC_FPS) + 1) / SRC_FPS
    s = np.sin(OMEGA * t)
    root_pos = np.tile([0.0, 0.0, 0.79], (t.size, 1))
    root_pos[:, 0] += amp_root * s
    half = 0.5 * amp_yaw * s
    root_quat = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], axis=1)
    joint_pos = np.tile(np.asarray(robot.spec.default_pos, dtype=float), (t.size, 1))
    joint_pos[:, 3] += amp_joint * s  # a knee
    return MotionClip(name="sine", source="<test>", fps=SRC_FPS, root_pos=root_pos, root_quat=root_quat,
                      joint_pos=joint_pos)


def on_grid() -> tuple[np.ndarray, np.ndarray]:
    """(50 Hz frames, their times) that coincide with interior source frames."""
    src = np.arange(0, round(SECONDS * SRC_FPS) + 1, 3)
    src = src[(src >= EDGE) & (src <= round(SECONDS * SRC_FPS) - EDGE)]
    return src * 5 // 3, src / SRC_FPS


def test_kernel_gain_is_the_gaussian_response():
    # sanity of the truth itself: a fine kernel approaches the continuous Gaussian's exp(−σ²ω²/2)
    sigma_t = 2.0 / SRC_FPS
    assert kernel_gain(OMEGA, 1 / SRC_FPS) == pytest.approx(np.exp(-(sigma_t * OMEGA) ** 2 / 2), rel=1e-3)
    assert SMOOTHING_SIGMA_FRAMES == 2.0


def test_root_linear_velocity_is_the_smoothed_source_rate_derivative(robot):
    amp = 0.2
    clip = analytic_clip(robot, amp_root=amp)
    v = import_clip(clip, measure(clip, robot), robot, HZ).velocities
    assert v.num_frames == round(SECONDS * HZ) + 1
    frames, t = on_grid()
    dt = 1 / SRC_FPS
    expected = amp * OMEGA * np.cos(OMEGA * t) * sinc(OMEGA, dt) * kernel_gain(OMEGA, dt)
    np.testing.assert_allclose(v.root_lin[frames, 0], expected, atol=1e-9)
    np.testing.assert_allclose(v.root_lin[:, 1:], 0.0, atol=1e-12)
    # smoothing at 50 Hz frames (differentiating the resampled clip) would give a visibly different amplitude
    wrong = amp * OMEGA * np.cos(OMEGA * t) * sinc(OMEGA, 1 / HZ) * kernel_gain(OMEGA, 1 / HZ)
    assert np.abs(v.root_lin[frames, 0] - wrong).max() > 0.05 * amp * OMEGA
    # between source frames the velocity is interpolated linearly: within the chord error of a sinusoid
    peak = amp * OMEGA * kernel_gain(OMEGA, dt)
    interior = slice(EDGE * 5 // 3 + 2, -(EDGE * 5 // 3 + 2))
    t50 = np.arange(v.num_frames) / HZ
    exact = amp * OMEGA * np.cos(OMEGA * t50) * sinc(OMEGA, dt) * kernel_gain(OMEGA, dt)
    np.testing.assert_allclose(v.root_lin[interior, 0], exact[interior], atol=peak * (OMEGA * dt) ** 2 / 8 + 1e-9)
    # every body translates with the root (joints still): the same smoothed velocity, no rotation
    np.testing.assert_allclose(v.body_lin[frames, :, 0], np.repeat(expected[:, None], v.body_lin.shape[1], 1),
                               atol=1e-6)  # float32
    np.testing.assert_allclose(v.body_ang, 0.0, atol=1e-6)


def test_root_and_body_angular_velocity_are_smoothed_source_rate_derivatives(robot):
    amp = 0.05
    clip = analytic_clip(robot, amp_yaw=amp)
    v = import_clip(clip, measure(clip, robot), robot, HZ).velocities
    frames, t = on_grid()
    dt = 1 / SRC_FPS
    expected = amp * OMEGA * np.cos(OMEGA * t) * sinc(OMEGA, dt) * kernel_gain(OMEGA, dt)
    # the quaternion difference turns a step Δ into 2 sin(Δ/2): linear up to Δ²/24 ≈ 1e-5 for Δ ≤ 0.016 rad
    tol = 3e-5 * amp * OMEGA
    np.testing.assert_allclose(v.root_ang[frames, 2], expected, atol=tol)
    np.testing.assert_allclose(v.root_ang[:, :2], 0.0, atol=1e-12)
    for b in range(v.body_ang.shape[1]):  # a rigid yaw: every body turns with the root
        np.testing.assert_allclose(v.body_ang[frames, b, 2], expected, atol=tol + 1e-6)


def test_joint_velocities_are_unsmoothed_source_rate_differences(robot):
    """The reference did not smooth joint velocities: only the central difference's sinc remains."""
    amp = 0.4
    clip = analytic_clip(robot, amp_joint=amp)
    v = import_clip(clip, measure(clip, robot), robot, HZ).velocities
    frames, t = on_grid()
    dt = 1 / SRC_FPS
    np.testing.assert_allclose(v.joint[frames, 3], amp * OMEGA * np.cos(OMEGA * t) * sinc(OMEGA, dt), atol=1e-9)
    np.testing.assert_allclose(np.delete(v.joint, 3, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(v.root_lin, 0.0, atol=1e-12)


def test_smoothing_pads_with_the_end_values():
    """scipy's mode "nearest": a step at the start stays a step's mean, constants stay constant."""
    x = np.zeros((40, 2))
    x[:, 1] = 3.0
    x[20:, 0] = 1.0
    y = smooth(x)
    np.testing.assert_allclose(y[:, 1], 3.0)
    assert y[0, 0] == pytest.approx(0.0, abs=1e-6) and y[-1, 0] == pytest.approx(1.0, abs=1e-6)
    assert y[19, 0] + y[20, 0] == pytest.approx(1.0)  # symmetric about the step
    np.testing.assert_array_equal(smooth(x[:1]), x[:1])


def test_reset_states_and_expert_observations_use_these_velocities(robot):
    from ufo_core.env.motion_states import MotionStates
    from ufo_core.motion.library import LibraryClip

    clip = analytic_clip(robot, amp_root=0.2, amp_yaw=0.05, amp_joint=0.4)
    data = import_clip(clip, measure(clip, robot), robot, HZ)
    lib_clip = LibraryClip(dataset="d", split="train", file="<test>", sha256="", cache_key="", data=data)
    m = MotionStates.from_clips([lib_clip], device=torch.device("cpu"))
    v = data.velocities
    for name, ref in (("root_lin_vel", v.root_lin), ("root_ang_vel", v.root_ang), ("joint_vel", v.joint),
                      ("body_lin_vel", v.body_lin), ("body_ang_vel", v.body_ang)):
        np.testing.assert_allclose(getattr(m, name).numpy(), ref, atol=1e-6, err_msg=name)


def test_deploy_plays_a_clip_with_the_velocities_training_imported(robot):
    """`ufo deploy --source file:...` sends the root and joint velocities that training's expert and reference
    states carry for the same clip (before 2026-12-23 it differentiated the resampled frames)."""
    from ufo_core.deploy.source import motion_frames

    clip = analytic_clip(robot, amp_root=0.2, amp_yaw=0.05, amp_joint=0.3)
    v = import_clip(clip, measure(clip, robot), robot, HZ).velocities
    frames = motion_frames(clip.root_pos, clip.root_quat, clip.joint_pos, SRC_FPS, HZ)
    assert len(frames) == v.num_frames
    np.testing.assert_allclose(frames.root_lin_vel, v.root_lin, atol=1e-6)
    np.testing.assert_allclose(frames.root_ang_vel, v.root_ang, atol=1e-6)
    np.testing.assert_allclose(frames.joint_vel, v.joint, atol=1e-6)


@pytest.mark.parametrize("frames", [2, 5, 40, 301])
def test_smoothing_equals_scipy_gaussian_filter1d_nearest(frames):
    """The deploy runtime cannot import scipy; its numpy smoothing must be the reference's filter exactly."""
    from scipy.ndimage import gaussian_filter1d

    x = np.random.default_rng(frames).normal(size=(frames, 3, 2))
    np.testing.assert_allclose(smooth(x), gaussian_filter1d(x, 2.0, axis=0, mode="nearest"), rtol=0, atol=1e-12)
