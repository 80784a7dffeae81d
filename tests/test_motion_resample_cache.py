"""Resampling against analytic trajectories, root angular velocity, and the content-addressed motion cache
(built from synthetic CSVs in tmp_path; no real data needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ufo_core import rotations
from ufo_core.errors import FormatVersionError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.library import import_file
from ufo_core.motion.readers import CsvSource
from ufo_core.motion.resample import resample
from ufo_core.robot.model import RobotModel

Z = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    from ufo_robots.g1 import g1_spec

    return RobotModel.load(g1_spec())


def yaw_quat(angle: np.ndarray) -> np.ndarray:
    """(…, 4) w, x, y, z rotation by `angle` about world z."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=-1)


def analytic_clip(fps: float, frames: int, *, rate: float = 2.0, joints: int = 3) -> MotionClip:
    """Joints and root position ramp linearly; the root yaws at a constant `rate` rad/s."""
    t = np.arange(frames) / fps
    slope = np.linspace(-1.5, 2.0, joints)
    offset = np.linspace(0.1, -0.3, joints)
    root = np.stack([0.4 * t, -0.2 * t + 1.0, 0.8 + 0.05 * t], axis=1)
    return MotionClip(name="ramp", source="<analytic>", fps=fps, root_pos=root, root_quat=yaw_quat(rate * t),
                      joint_pos=offset + slope * t[:, None])


# --------------------------------------------------------------------------------------------- resampling


def test_resample_linear_ramp_is_exact():
    clip = analytic_clip(30.0, 91)  # 3 s
    out = resample(clip, 50.0)
    t = np.arange(151) / 50.0
    assert out.fps == 50.0 and out.num_frames == 151
    assert out.duration == pytest.approx(clip.duration, abs=1e-12)
    slope = np.linspace(-1.5, 2.0, 3)
    offset = np.linspace(0.1, -0.3, 3)
    np.testing.assert_allclose(out.joint_pos, offset + slope * t[:, None], atol=1e-12, rtol=0)
    np.testing.assert_allclose(out.root_pos, np.stack([0.4 * t, -0.2 * t + 1.0, 0.8 + 0.05 * t], axis=1),
                               atol=1e-12, rtol=0)


@pytest.mark.parametrize("rate", [2.0, -3.5])
def test_resample_constant_yaw_is_exact(rate):
    """Slerp of a constant-rate rotation gives the rotation at the new times exactly, through the w < 0
    hemisphere too (3 s at 2 rad/s is 6 rad)."""
    clip = analytic_clip(30.0, 91, rate=rate)
    out = resample(clip, 50.0)
    t = np.arange(151) / 50.0
    np.testing.assert_allclose(out.root_quat, yaw_quat(rate * t), atol=1e-12, rtol=0)
    np.testing.assert_allclose(rotations.yaw(out.root_quat), np.angle(np.exp(1j * rate * t)), atol=1e-12)


@pytest.mark.parametrize(("src", "frames", "dst"), [(30.0, 91, 50.0), (60.0, 181, 50.0), (120.0, 361, 50.0),
                                                   (50.0, 151, 30.0), (30.0, 91, 30.0)])
def test_resample_preserves_duration(src, frames, dst):
    clip = analytic_clip(src, frames)
    out = resample(clip, dst)
    assert out.duration == pytest.approx(clip.duration, abs=1e-12)
    assert out.num_frames == round(clip.duration * dst) + 1
    np.testing.assert_allclose(out.root_pos[[0, -1]], clip.root_pos[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(out.joint_pos[[0, -1]], clip.joint_pos[[0, -1]], atol=1e-12)


def test_resample_keeps_frames_up_to_the_duration():
    clip = analytic_clip(30.0, 32)  # 31/30 s: 50 fps frames at k/50 ≤ 1.0333 s
    out = resample(clip, 50.0)
    assert out.num_frames == 52
    assert (out.num_frames - 1) / 50.0 <= clip.duration
    np.testing.assert_allclose(out.joint_pos, analytic_clip(50.0, 52).joint_pos, atol=1e-12)


def test_slerp_midpoint_is_the_half_angle_rotation():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.01, 3.0, size=(64, 1))
    q0 = rotations.normalize(rng.normal(size=(64, 4)))
    rel = rotations.from_axis_angle(axes * angles)
    q1 = rotations.multiply(rel, q0)
    mid = rotations.slerp(q0, q1, np.full(64, 0.5))
    expected = rotations.multiply(rotations.from_axis_angle(axes * angles / 2), q0)
    np.testing.assert_allclose(mid, expected, atol=1e-12)
    # between yaw a and yaw b the midpoint is yaw (a + b) / 2, whichever sign the end quaternion has
    a, b = 0.3, 1.7
    mid = rotations.slerp(yaw_quat(a), -yaw_quat(b), 0.5)
    np.testing.assert_allclose(mid, yaw_quat((a + b) / 2), atol=1e-12)


@pytest.mark.parametrize("rate", [2.0, -0.7])
def test_angular_velocity_of_constant_yaw(rate):
    clip = analytic_clip(30.0, 91, rate=rate)
    for c in (clip, resample(clip, 50.0)):
        omega = c.root_ang_vel()
        assert omega.shape == (c.num_frames, 3)
        # central differences of the quaternion give rate · sin(h)/h, h = rate·dt/2: 2e-4 relative at 30 fps
        np.testing.assert_allclose(omega[:, 2], rate, rtol=1e-3)
        np.testing.assert_allclose(omega[:, :2], 0.0, atol=1e-12)


# -------------------------------------------------------------------------------------------------- cache


def write_synthetic_csv(path: Path, robot: RobotModel, *, frames: int = 40, phase: float = 0.0) -> Path:
    """A plausible headerless G1 CSV: standing height, slow yaw, joints near default."""
    t = np.arange(frames) / 30.0
    q = yaw_quat(0.5 * t + phase)
    root = np.stack([0.3 * t, 0.0 * t, 0.79 + 0.01 * np.sin(t)], axis=1)
    joints = np.asarray(robot.spec.default_pos) + 0.05 * np.sin(2 * t[:, None] + np.arange(29) + phase)
    table = np.concatenate([root, q[:, [1, 2, 3, 0]], joints], axis=1)
    path.write_text("".join(",".join(repr(float(v)) for v in row) + "\n" for row in table))
    return path


def _snapshot(root: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def _import(path: Path, robot: RobotModel, cache: MotionCache, fps: float | None = 30.0,
            control_hz: float = 50.0):
    return import_file(path, robot, source=CsvSource(), fps=fps, control_hz=control_hz, cache=cache)


def test_second_import_is_a_cache_hit(tmp_path, robot):
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    digest, key, first = _import(src, robot, cache)
    entry = cache.path(key)
    before = _snapshot(cache.root)
    assert list(before) == [entry]
    assert not [p for p in cache.root.rglob(".*.partial*")]

    digest2, key2, second = _import(src, robot, cache)
    assert (digest2, key2) == (digest, key)
    assert _snapshot(cache.root) == before  # nothing new, entry not rewritten
    assert len(second) == len(first) == 1
    a, b = first[0], second[0]
    assert b.clip.name == a.clip.name and b.clip.fps == a.clip.fps == 50.0 and b.clip.source == a.clip.source
    for field in ("root_pos", "root_quat", "joint_pos"):
        np.testing.assert_array_equal(getattr(b.clip, field), getattr(a.clip, field))
    np.testing.assert_array_equal(b.bodies.pos, a.bodies.pos)
    np.testing.assert_array_equal(b.bodies.quat, a.bodies.quat)
    np.testing.assert_array_equal(b.bodies.lowest_foot_z, a.bodies.lowest_foot_z)
    assert b.report == a.report


def test_changed_byte_gives_a_different_key(tmp_path, robot):
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    digest, key, first = _import(src, robot, cache)
    text = src.read_text()
    i = text.index(",") - 1  # last digit of the first cell
    src.write_text(text[:i] + ("1" if text[i] != "1" else "2") + text[i + 1:])
    digest2, key2, second = _import(src, robot, cache)
    assert digest2 != digest and key2 != key
    assert len(_snapshot(cache.root)) == 2
    assert not np.array_equal(second[0].clip.root_pos, first[0].clip.root_pos)


def test_fps_override_and_control_rate_change_the_key(tmp_path, robot):
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    _, key30, clips30 = _import(src, robot, cache, fps=30.0)
    _, key60, clips60 = _import(src, robot, cache, fps=60.0)
    _, key30_hz, _ = _import(src, robot, cache, fps=30.0, control_hz=25.0)
    assert len({key30, key60, key30_hz}) == 3
    assert clips30[0].report.fps == 30.0 and clips60[0].report.fps == 60.0
    assert clips60[0].clip.duration == pytest.approx(clips30[0].clip.duration / 2, abs=1 / 50)
    assert len(_snapshot(cache.root)) == 3


def _rewrite_header(entry: Path, **changes) -> None:
    with np.load(entry, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(bytes(arrays["header"]).decode())
    header.update(changes)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with entry.open("wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize(("changes", "words"), [
    ({"format_version": 99, "ufo_version": "9.9.9"},
     ["format version 99", "9.9.9", "reads version 3", "Rebuild"]),
    ({"format": "manifest"}, ["expected a ufo 'motion-cache' file", "manifest"]),
])
def test_cache_entry_of_another_version_is_refused(tmp_path, robot, changes, words):
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    _, key, _ = _import(src, robot, cache)
    entry = cache.path(key)
    _rewrite_header(entry, **changes)
    with pytest.raises(FormatVersionError) as info:
        _import(src, robot, cache)
    message = str(info.value)
    assert str(entry) in message
    for word in words:
        assert word in message
    with pytest.raises(FormatVersionError):
        cache.load(key, src)


def test_cache_entry_layout_and_dtypes(tmp_path, robot):
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    _, key, _ = _import(src, robot, cache)
    entry = cache.path(key)
    assert entry.parent.name == key[:2] and entry.name == f"{key}.npz"
    with np.load(entry, allow_pickle=False) as npz:
        header = json.loads(bytes(npz["header"]).decode())
        # 2: the velocities (from the source rate, body ones smoothed) are stored with the clip; 3: its SHA-256
        assert header["format"] == "motion-cache" and header["format_version"] == 3
        for k in ("root_lin", "root_ang", "joint"):
            assert npz[f"0/vel_{k}"].dtype == np.float64, k
        for k in ("body_lin", "body_ang"):
            assert npz[f"0/vel_{k}"].dtype == np.float32, k
            assert npz[f"0/vel_{k}"].shape == npz["0/body_pos"].shape, k
        assert npz["0/body_pos"].dtype == np.float32
        assert npz["0/body_quat"].dtype == np.float32
        assert npz["0/root_pos"].dtype == np.float64
        assert npz["0/joint_pos"].dtype == np.float64
        assert npz["0/body_pos"].shape == (npz["0/root_pos"].shape[0], len(robot.body_names), 3)
    hit = _import(src, robot, cache)[2][0]
    assert hit.bodies.pos.dtype == np.float32 and hit.bodies.quat.dtype == np.float32


def test_two_files_with_the_same_bytes_share_an_entry(tmp_path, robot):
    a = write_synthetic_csv(tmp_path / "a.csv", robot)
    b = tmp_path / "b.csv"
    b.write_bytes(a.read_bytes())
    cache = MotionCache(tmp_path / "cache")
    _, key_a, _ = _import(a, robot, cache)
    _, key_b, _ = _import(b, robot, cache)
    assert key_a == key_b
    assert len(_snapshot(cache.root)) == 1


def test_cold_and_warm_imports_give_identical_bodies(tmp_path, robot):
    """A cache hit returns exactly what the cold import returned (body poses float32 in both)."""
    src = write_synthetic_csv(tmp_path / "clip.csv", robot)
    cache = MotionCache(tmp_path / "cache")
    cold = _import(src, robot, cache)[2][0]
    warm = _import(src, robot, cache)[2][0]
    for field in ("pos", "quat", "foot_z", "lowest_foot_z"):
        a, b = getattr(cold.bodies, field), getattr(warm.bodies, field)
        assert a.dtype == b.dtype, field
        np.testing.assert_array_equal(a, b)
    for field in ("root_lin", "root_ang", "joint", "body_lin", "body_ang"):
        a, b = getattr(cold.velocities, field), getattr(warm.velocities, field)
        assert a.dtype == b.dtype, field
        np.testing.assert_array_equal(a, b)


def test_identical_files_keep_their_own_names(tmp_path, robot):
    a = write_synthetic_csv(tmp_path / "walk1_subject1.csv", robot)
    b = tmp_path / "held_out" / "run1_subject5.csv"
    b.parent.mkdir()
    b.write_bytes(a.read_bytes())
    cache = MotionCache(tmp_path / "cache")
    _import(a, robot, cache)
    clip_b = _import(b, robot, cache)[2][0].clip
    assert (clip_b.name, clip_b.source) == ("run1_subject5", str(b))
