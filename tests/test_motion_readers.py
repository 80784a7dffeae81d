"""The motion readers on the real data in `../shared/data/motions` (skipped when it is absent): every G1 CSV
imports and validates, header CSVs round-trip, and the NPZ / pickle variants of a clip agree with its CSV."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from ufo_core.errors import MotionDataError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.clip import RawMotion
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest
from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.motion.validate import conform
from ufo_core.robot.model import RobotModel

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
ROOT_COLUMNS = ["root_pos_x", "root_pos_y", "root_pos_z", "root_quat_x", "root_quat_y", "root_quat_z",
                "root_quat_w"]

pytestmark = pytest.mark.skipif(not (DATA / "index.csv").is_file(),
                                reason=f"real motion data absent ({DATA})")


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    from ufo_robots.g1 import g1_spec

    return RobotModel.load(g1_spec())


@pytest.fixture(scope="module")
def index() -> dict[str, dict[str, str]]:
    with (DATA / "index.csv").open(newline="") as fh:
        return {row["path"]: row for row in csv.DictReader(fh)}


def _read_one(source, path: Path, robot: RobotModel, fps: float | None = None) -> RawMotion:
    raws = source.read(path, robot.spec, fps=fps)
    assert len(raws) == 1
    return raws[0]


def _same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest componentwise difference between quaternion trajectories, up to the sign of each quaternion."""
    return float(np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1)).max())


# -------------------------------------------------------------------------------------------- all G1 CSVs


def test_all_g1_csvs_import_and_validate(tmp_path, robot, index):
    """All 40 LAFAN1 and 59 g1_moves CSVs through a manifest: frames as the index says, no LAFAN1 joint-limit
    violations, LAFAN1 feet on the ground (~15 s cold)."""
    manifest = Manifest(robot="g1", control_hz=50.0, datasets=[
        DatasetEntry(name="lafan1", paths=["lafan1_g1/*.csv"], fps=30.0, weight=0.95),
        DatasetEntry(name="g1_moves", paths=["g1_moves/*/*.csv"], fps=60.0, split="test"),
    ])
    library = MotionLibrary.from_manifest(manifest, DATA, robot, cache=MotionCache(tmp_path))
    by_dataset = {name: [c for c in library.clips if c.dataset == name] for name in ("lafan1", "g1_moves")}
    assert len(by_dataset["lafan1"]) == 40
    assert len(by_dataset["g1_moves"]) == 59
    assert len({c.clip.name for c in by_dataset["lafan1"]}) == 40
    assert {c.split for c in by_dataset["lafan1"]} == {"train"}
    assert {c.split for c in by_dataset["g1_moves"]} == {"test"}
    assert library.weights == {"lafan1": 1.0}

    for c in library.clips:
        rel = Path(c.file).resolve().relative_to(DATA.resolve()).as_posix()
        report = c.data.report
        assert report.frames == int(index[rel]["frames"]), rel
        assert report.fps == (30.0 if c.dataset == "lafan1" else 60.0)
        assert c.clip.fps == 50.0
        assert c.clip.duration == pytest.approx(report.seconds, abs=1 / 50)
        assert c.data.bodies.pos.shape == (c.clip.num_frames, len(robot.body_names), 3)
        assert np.all(np.isfinite(c.data.bodies.lowest_foot_z))
        assert np.allclose(np.linalg.norm(c.clip.root_quat, axis=1), 1.0)

    for c in by_dataset["lafan1"]:
        assert c.data.report.limit_violation_pct == 0.0, (c.clip.name, c.data.report.worst_joint)
        foot = float(np.median(c.data.bodies.lowest_foot_z))
        assert -0.02 <= foot <= 0.03, (c.clip.name, foot)
    total_frames = sum(c.data.report.frames for c in by_dataset["lafan1"])
    assert total_frames == 264_705


# -------------------------------------------------------------------------------------------- header CSVs


def _lafan_table(name: str = "dance1_subject2.csv", rows: int | None = None) -> tuple[Path, np.ndarray]:
    path = DATA / "lafan1_g1" / name
    table = np.loadtxt(path, delimiter=",", max_rows=rows)
    return path, table


def _write_header_csv(path: Path, header: list[str], table: np.ndarray) -> Path:
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in table)
    path.write_text(",".join(header) + "\n" + body + "\n")
    return path


def test_header_csv_round_trip(tmp_path, robot):
    """A LAFAN1 clip rewritten with named columns, a 30 fps time column and the columns in shuffled order
    reads back to the same clip, with fps from the time column."""
    original, table = _lafan_table()
    frames = table.shape[0]
    names = ["time", *ROOT_COLUMNS, *robot.spec.joint_names]
    full = np.concatenate([(np.arange(frames) / 30.0)[:, None], table], axis=1)
    order = np.random.default_rng(7).permutation(len(names))
    assert not np.array_equal(order, np.arange(len(names)))
    path = _write_header_csv(tmp_path / "named.csv", [names[i] for i in order], full[:, order])

    raw = _read_one(CsvSource(), path, robot)
    assert raw.fps is None and raw.time is not None
    assert raw.where("joint_pos", 0, 0)[0] == 2  # frame 0 is file row 2, under the header
    clip, report = conform(raw, robot)
    reference, _ = conform(_read_one(CsvSource(), original, robot, fps=30.0), robot)

    assert clip.fps == pytest.approx(30.0, rel=1e-9)
    assert report.frames == frames
    np.testing.assert_array_equal(clip.joint_pos, reference.joint_pos)
    np.testing.assert_array_equal(clip.root_pos, reference.root_pos)
    np.testing.assert_array_equal(clip.root_quat, reference.root_quat)
    np.testing.assert_array_equal(clip.joint_pos, table[:, 7:])


def test_header_csv_with_dof_index_columns(tmp_path, robot):
    """`dof_0 … dof_28` columns, shuffled, are put back in index order (the robot's control order)."""
    _, table = _lafan_table(rows=120)
    names = [*ROOT_COLUMNS, *[f"dof_{i}" for i in range(29)]]
    order = np.random.default_rng(3).permutation(len(names))
    path = _write_header_csv(tmp_path / "dofs.csv", [names[i] for i in order], table[:, order])
    raw = _read_one(CsvSource(), path, robot, fps=30.0)
    assert raw.joint_names is None
    clip, _ = conform(raw, robot)
    np.testing.assert_array_equal(clip.joint_pos, table[:, 7:])


@pytest.mark.parametrize("style", ["no_suffix", "upper", "mixed_suffix"])
def test_joint_aliases_map(tmp_path, robot, style):
    """Joint names without the `_joint` suffix or in another case map onto the robot's joints."""
    _, table = _lafan_table(rows=90)
    joints = robot.spec.joint_names
    spelled = {
        "no_suffix": [j.removesuffix("_joint") for j in joints],
        "upper": [j.upper() for j in joints],
        "mixed_suffix": [j.removesuffix("_joint").title() + ("_JOINT" if i % 2 else "")
                         for i, j in enumerate(joints)],
    }[style]
    for name, joint in zip(spelled, joints, strict=True):
        assert name != joint and robot.spec.canonical_joint_name(name) == joint
    order = [*range(7), *(7 + np.random.default_rng(11).permutation(29))]
    names = [*ROOT_COLUMNS, *spelled]
    path = _write_header_csv(tmp_path / f"{style}.csv", [names[i] for i in order], table[:, order])
    raw = _read_one(CsvSource(), path, robot, fps=30.0)
    assert raw.joint_names is not None
    clip, _ = conform(raw, robot)
    np.testing.assert_array_equal(clip.joint_pos, table[:, 7:])


# ---------------------------------------------------------------------------------------------------- NPZ


def test_mjlab_npz_matches_its_csv(robot):
    """mjlab's csv_to_npz output holds CSV frames 0 … N-2 (it drops the last frame): frame k of the NPZ is
    frame k of the CSV, to float32 precision."""
    npz_raw = _read_one(NpzSource(), DATA / "g1_moves" / "npz_samples" / "B_HandsUp.npz", robot)
    csv_raw = _read_one(CsvSource(), DATA / "g1_moves" / "bonus" / "B_HandsUp.csv", robot, fps=60.0)
    assert npz_raw.fps == 60.0
    npz_clip, _ = conform(npz_raw, robot)
    csv_clip, _ = conform(csv_raw, robot)
    n = npz_clip.num_frames
    assert (n, csv_clip.num_frames) == (441, 442)

    joint_err = np.abs(npz_clip.joint_pos - csv_clip.joint_pos[:n])
    assert joint_err.max() < 2e-5
    assert np.median(joint_err) < 1e-7
    np.testing.assert_allclose(npz_clip.root_pos, csv_clip.root_pos[:n], atol=1e-6)
    assert _same_rotation(npz_clip.root_quat, csv_clip.root_quat[:n]) < 2e-6
    # shifted by one frame it does not match: the alignment above is the right one
    assert np.abs(npz_clip.joint_pos[:-1] - csv_clip.joint_pos[1:n]).max() > 1e-2


def test_mimickit_robotstate_npz_matches_pkl(robot):
    pkl, _ = conform(_read_one(PickleSource(), DATA / "mimickit_g1" / "g1_walk.pkl", robot), robot)
    npz, _ = conform(_read_one(NpzSource(), DATA / "mimickit_g1" / "g1_walk.npz", robot), robot)
    assert npz.fps == pkl.fps == 120.0
    np.testing.assert_allclose(npz.joint_pos, pkl.joint_pos, atol=1e-4)
    np.testing.assert_allclose(npz.root_pos, pkl.root_pos, atol=1e-4)
    assert _same_rotation(npz.root_quat, pkl.root_quat) < 1e-4


# ------------------------------------------------------------------------------------------------ pickles


def test_mimickit_pkl_equals_converted_csv(robot):
    """The pickled `anim.motion.Motion` (exp-map root) equals the converted CSV (quaternion root)."""
    raw = _read_one(PickleSource(), DATA / "mimickit_g1" / "g1_walk.pkl", robot)
    assert raw.fps == 120.0 and raw.joint_pos.shape == (125, 29)
    pkl, _ = conform(raw, robot)
    csv_raw = _read_one(CsvSource(), DATA / "mimickit_g1" / "g1_walk.csv", robot, fps=120.0)
    converted, _ = conform(csv_raw, robot)
    np.testing.assert_allclose(pkl.joint_pos, converted.joint_pos, atol=1e-4, rtol=0)
    np.testing.assert_allclose(pkl.root_pos, converted.root_pos, atol=1e-4, rtol=0)
    assert _same_rotation(pkl.root_quat, converted.root_quat) < 1e-4


def test_mimickit_k1_pkl_loads_raw(robot):
    path = DATA / "mimickit_k1" / "k1_roundkick_mix_aligned_clamp.pkl"
    raw = _read_one(PickleSource(), path, robot)
    assert raw.joint_pos.shape == (282, 22)
    assert raw.root_pos.shape == (282, 3)
    assert raw.root_quat.shape == (282, 4)
    assert raw.fps == 30.0 and raw.joint_names is None
    np.testing.assert_allclose(np.linalg.norm(raw.root_quat, axis=1), 1.0, atol=1e-9)
    # a K1 clip is not a G1 clip
    with pytest.raises(MotionDataError, match="22 joint columns but robot 'g1' has 29"):
        conform(raw, robot)


def test_gmr_t1_pkl_loads_raw(robot):
    raw = _read_one(PickleSource(), DATA / "gmr_booster_t1" / "booster_t1_29dof_walk1_subject1.pkl", robot)
    assert raw.joint_pos.shape == (7839, 27)
    assert raw.root_pos.shape == (7839, 3)
    assert raw.root_quat.shape == (7839, 4)
    assert raw.fps == 30.0
    np.testing.assert_allclose(np.linalg.norm(raw.root_quat, axis=1), 1.0, atol=1e-4)
    # the converted CSV (root xyzw + 27 dofs) holds the same numbers
    table = np.loadtxt(DATA / "gmr_booster_t1" / "booster_t1_29dof_walk1_subject1.csv", delimiter=",")
    assert table.shape == (7839, 34)
    np.testing.assert_allclose(raw.joint_pos, table[:, 7:], atol=1e-5)
    np.testing.assert_allclose(raw.root_pos, table[:, :3], atol=1e-5)
    assert _same_rotation(raw.root_quat, table[:, [6, 3, 4, 5]]) < 1e-5
