"""Malformed motion files: each must fail with one clear MotionDataError that names the file (and, where it
applies, the row and column), and a failed import must leave nothing in the cache.

Bad files are built in tmp_path, from scratch or from the first rows of a real LAFAN1 G1 CSV (copied, never
modified in place); the real-data cases skip when `../shared/data/motions` is absent.
"""

from __future__ import annotations

import os
import pickle
import shlex
from pathlib import Path

import numpy as np
import pytest

from ufo_core.errors import MotionDataError, UfoError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary, import_file
from ufo_core.motion.manifest import DatasetEntry, Manifest
from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
LAFAN_CSV = DATA / "lafan1_g1" / "walk1_subject1.csv"
H1_CSV = DATA / "lafan1_h1" / "walk1_subject1.csv"
MJLAB_NPZ = DATA / "g1_moves" / "npz_samples" / "B_HandsUp.npz"
MIMICKIT_PKL = DATA / "mimickit_g1" / "g1_walk.pkl"
ROOT_COLUMNS = ["root_pos_x", "root_pos_y", "root_pos_z", "root_quat_x", "root_quat_y", "root_quat_z",
                "root_quat_w"]


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"real motion data not available ({path})")
    return path


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    from ufo_robots.g1 import g1_spec

    return RobotModel.load(g1_spec())


@pytest.fixture
def rows() -> list[list[str]]:
    """The first 60 rows of a real LAFAN1 G1 CSV, as cells (36 per row, no header)."""
    with _need(LAFAN_CSV).open() as fh:
        lines = [next(fh) for _ in range(60)]
    cells = [line.strip().split(",") for line in lines]
    assert all(len(c) == 36 for c in cells)
    return cells


@pytest.fixture
def cache_dir(tmp_path: Path) -> Path:
    return tmp_path / "cache"


def _write_rows(path: Path, rows: list[list[str]]) -> Path:
    path.write_text("".join(",".join(r) + "\n" for r in rows))
    return path


def _header_csv(path: Path, rows: list[list[str]], times: list[float], joint_names: list[str]) -> Path:
    """A header CSV: time, root_pos_x/y/z, root_quat_x/y/z/w, joints by name (LAFAN1 cell order)."""
    header = ["time", *ROOT_COLUMNS, *joint_names]
    lines = [",".join(header)] + [",".join([repr(t), *r[:7 + len(joint_names)]]) for t, r in zip(times, rows,
                                                                                                  strict=False)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _assert_cache_empty(cache_dir: Path) -> None:
    leftovers = [p for p in cache_dir.rglob("*") if p.is_file()] if cache_dir.exists() else []
    assert leftovers == [], f"a failed import left files in the cache: {leftovers}"


def expect_error(path: Path, robot: RobotModel, cache_dir: Path, *words: str, source=None,
                 fps: float | None = 30.0) -> MotionDataError:
    """Import `path` with a cache; it must raise one MotionDataError naming the file and containing `words`,
    and leave the cache without entries or temporary files."""
    source = source if source is not None else CsvSource()
    with pytest.raises(MotionDataError) as info:
        import_file(path, robot, source=source, fps=fps, control_hz=50.0, cache=MotionCache(cache_dir))
    err = info.value
    message = str(err)
    assert err.path == str(path)
    assert message.startswith(str(path)), message
    assert path.name in message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"
    _assert_cache_empty(cache_dir)
    return err


# --------------------------------------------------------------------------------------------- CSV layout


def test_headerless_wrong_column_count(tmp_path, rows, robot, cache_dir):
    path = _write_rows(tmp_path / "cols35.csv", [r[:35] for r in rows])
    err = expect_error(path, robot, cache_dir, "has 35 columns", "needs 36", "37", "'g1'")
    assert err.row == 1


def test_row_with_different_column_count_names_the_row(tmp_path, rows, robot, cache_dir):
    rows[4] = rows[4][:30]
    path = _write_rows(tmp_path / "ragged.csv", rows)
    err = expect_error(path, robot, cache_dir, "row 5", "has 30 columns", "36")
    assert err.row == 5


def test_wrong_robot_h1_csv_read_for_g1(tmp_path, robot, cache_dir):
    with _need(H1_CSV).open() as fh:
        lines = [next(fh) for _ in range(60)]
    path = tmp_path / "h1_walk1_subject1.csv"
    path.write_text("".join(lines))
    expect_error(path, robot, cache_dir, "has 26 columns", "robot 'g1'", "needs 36", "Wrong robot")


def test_empty_file(tmp_path, robot, cache_dir):
    path = tmp_path / "empty.csv"
    path.write_text("")
    expect_error(path, robot, cache_dir, "empty")


def test_whitespace_only_file(tmp_path, robot, cache_dir):
    path = tmp_path / "blank.csv"
    path.write_text("   \n\t\n  \r\n\n")
    expect_error(path, robot, cache_dir, "empty")


def test_binary_bytes_in_csv(tmp_path, robot, cache_dir):
    path = tmp_path / "binary.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x81" * 10)
    expect_error(path, robot, cache_dir, "not a text file")


def test_header_names_and_row_width_disagree(tmp_path, rows, robot, cache_dir):
    from ufo_robots.g1 import g1_spec

    names = g1_spec().joint_names
    path = tmp_path / "short_header.csv"
    header = ",".join([*ROOT_COLUMNS, *names[:-1]])  # 35 names over 36-value rows
    path.write_text(header + "\n" + "".join(",".join(r) + "\n" for r in rows))
    err = expect_error(path, robot, cache_dir, "header has 35 names", "36 values", "row 1")
    assert err.row == 1


def test_duplicate_column_names(tmp_path, rows, robot, cache_dir):
    from ufo_robots.g1 import g1_spec

    names = g1_spec().joint_names
    names = [*names[:-1], names[0]]
    path = tmp_path / "dup_columns.csv"
    path.write_text(",".join([*ROOT_COLUMNS, *names]) + "\n" + "".join(",".join(r) + "\n" for r in rows))
    expect_error(path, robot, cache_dir, "duplicate column names", names[0])


# -------------------------------------------------------------------------------------------- cell values


def test_nan_names_row_and_column(tmp_path, rows, robot, cache_dir):
    rows[4][9] = "nan"  # file row 5, column 10 (left_knee)
    path = _write_rows(tmp_path / "nan.csv", rows)
    err = expect_error(path, robot, cache_dir, "row 5", "column 10", "not finite", "nan")
    assert (err.row, err.column) == (5, "10")


def test_inf_names_row_and_column(tmp_path, rows, robot, cache_dir):
    rows[11][1] = "-inf"  # file row 12, column 2 (root y)
    rows[20][0] = "inf"
    path = _write_rows(tmp_path / "inf.csv", rows)
    err = expect_error(path, robot, cache_dir, "row 12", "column 2", "-inf", "not finite", "2 such values")
    assert (err.row, err.column) == (12, "2")


def test_quaternion_with_norm_half(tmp_path, rows, robot, cache_dir):
    quat = np.array([float(v) for v in rows[6][3:7]]) * 0.5
    rows[6][3:7] = [repr(float(v)) for v in quat]
    path = _write_rows(tmp_path / "quat_half.csv", rows)
    err = expect_error(path, robot, cache_dir, "row 7", "quaternion", "norm 0.5000", "1 frames", "x, y, z, w")
    assert err.row == 7


def test_text_in_number_field_names_row_and_column(tmp_path, rows, robot, cache_dir):
    rows[4][9] = "0.3x"
    path = _write_rows(tmp_path / "text.csv", rows)
    err = expect_error(path, robot, cache_dir, "row 5", "column 10", "'0.3x' is not a number")
    assert (err.row, err.column) == (5, 10)


def test_root_height_in_centimetres(tmp_path, rows, robot, cache_dir):
    for r in rows:
        r[2] = repr(float(r[2]) * 100.0)
    path = _write_rows(tmp_path / "centimetres.csv", rows)
    err = expect_error(path, robot, cache_dir, "root height", "implausible", "cm", "0.785")
    assert err.column == "root z"


def test_only_one_frame(tmp_path, rows, robot, cache_dir):
    path = _write_rows(tmp_path / "one_frame.csv", rows[:1])
    expect_error(path, robot, cache_dir, "1 frame", "at least 2")


# -------------------------------------------------------------------------------------- frame rate / time


def test_headerless_csv_without_fps_asks_for_fps(tmp_path, rows, robot, cache_dir):
    path = _write_rows(tmp_path / "no_fps.csv", rows)
    expect_error(path, robot, cache_dir, "frame rate unknown", "--fps", "fps:", fps=None)


def test_given_fps_out_of_range(tmp_path, rows, robot, cache_dir):
    """A given rate out of range is the option's (or the manifest field's) fault, not a column of the file."""
    path = _write_rows(tmp_path / "fast.csv", rows)
    err = expect_error(path, robot, cache_dir, "frame rate given", "5000", "outside", "option --fps",
                       "field `fps:`", fps=5000.0)
    assert err.column is None and "column" not in str(err)


def test_duplicate_time_stamps(tmp_path, rows, robot, cache_dir):
    times = [k / 30 for k in range(len(rows))]
    times[5] = times[4]  # data frame 5 = file row 7 (row 1 is the header)
    path = _header_csv(tmp_path / "dup_time.csv", rows, times, robot.spec.joint_names)
    err = expect_error(path, robot, cache_dir, "row 7", "column time", "strictly increase", fps=None)
    assert (err.row, err.column) == (7, "time")


def test_decreasing_time(tmp_path, rows, robot, cache_dir):
    times = [k / 30 for k in range(len(rows))]
    times[20] = times[10]
    path = _header_csv(tmp_path / "back_in_time.csv", rows, times, robot.spec.joint_names)
    err = expect_error(path, robot, cache_dir, "row 22", "column time", "strictly increase",
                       f"{times[10]} follows {times[19]}", fps=None)
    assert err.row == 22


# -------------------------------------------------------------------------------------------- joint names


def test_header_with_unknown_joint(tmp_path, rows, robot, cache_dir):
    names = list(robot.spec.joint_names)
    names[3] = "left_kneecap_joint"
    path = _header_csv(tmp_path / "unknown_joint.csv", rows, [k / 30 for k in range(len(rows))], names)
    err = expect_error(path, robot, cache_dir, "left_kneecap_joint", "column", "not joints of robot 'g1'",
                       "joint_aliases", fps=None)
    assert err.column == "left_kneecap_joint"


def test_header_missing_a_joint(tmp_path, rows, robot, cache_dir):
    names = robot.spec.joint_names[:-1]  # drops right_wrist_yaw_joint (and its cells)
    path = _header_csv(tmp_path / "missing_joint.csv", rows, [k / 30 for k in range(len(rows))], names)
    expect_error(path, robot, cache_dir, "lacks joints", "right_wrist_yaw_joint", fps=None)


def test_header_two_columns_for_one_joint(tmp_path, rows, robot, cache_dir):
    names = list(robot.spec.joint_names)
    names[1] = "LEFT_HIP_PITCH"  # an alias of column 0's joint, in place of left_hip_roll_joint
    path = _header_csv(tmp_path / "alias_twice.csv", rows, [k / 30 for k in range(len(rows))], names)
    expect_error(path, robot, cache_dir, "same joint", "left_hip_pitch_joint", fps=None)


# ----------------------------------------------------------------------------------------- unknown format


@pytest.mark.parametrize("name", ["walk.bvh", "walk.txt"])
def test_unknown_format(tmp_path, name, robot, cache_dir):
    path = tmp_path / name
    path.write_text("HIERARCHY\nROOT Hips\n")
    with pytest.raises(MotionDataError) as info:
        get_registry().motion_source_for(path)
    message = str(info.value)
    assert name in message and "unknown motion format" in message and ".csv" in message

    # the same file through a manifest import: refused, nothing cached
    manifest = Manifest(robot="g1", datasets=[DatasetEntry(name="bad", paths=[name], fps=30.0)])
    with pytest.raises(MotionDataError, match="unknown motion format"):
        MotionLibrary.from_manifest(manifest, tmp_path, robot, cache=MotionCache(cache_dir))
    _assert_cache_empty(cache_dir)


# ---------------------------------------------------------------------------------------------------- NPZ


def test_truncated_npz(tmp_path, robot, cache_dir):
    data = _need(MJLAB_NPZ).read_bytes()
    path = tmp_path / "B_HandsUp_truncated.npz"
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, robot, cache_dir, "truncated or corrupt NPZ", source=NpzSource(), fps=None)


def test_npz_with_pickled_object_array_is_refused(tmp_path, robot, cache_dir):
    path = tmp_path / "objects.npz"
    frames = 40
    root_pos = np.tile([0.0, 0.0, 0.79], (frames, 1))
    root_quat = np.array([[0.0, 0.0, 0.0, 1.0]] * frames, dtype=object)
    np.savez(path, fps=np.array([30.0]), root_pos=root_pos, root_quat=root_quat,
             dof_pos=np.zeros((frames, 29)))
    expect_error(path, robot, cache_dir, "pickled objects", "does not load", source=NpzSource(), fps=None)


def test_npz_with_unknown_layout(tmp_path, robot, cache_dir):
    path = tmp_path / "layout.npz"
    np.savez(path, positions=np.zeros((10, 36)))
    expect_error(path, robot, cache_dir, "unknown NPZ layout", "positions", source=NpzSource(), fps=None)


# ------------------------------------------------------------------------------------------------- pickle


class _Payload:
    """Unpickling this calls `func(arg)`."""

    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return (self.func, (self.arg,))


def _payloads(marker: Path) -> dict[str, _Payload]:
    return {"os.system": _Payload(os.system, f"touch {shlex.quote(str(marker))}"),
            "builtins.exec": _Payload(exec, f"open({str(marker)!r}, 'w').close()")}


@pytest.mark.parametrize("kind", ["os.system", "builtins.exec"])
@pytest.mark.parametrize("nested", [False, True], ids=["top", "in-mimickit-dict"])
def test_pickle_naming_a_foreign_callable_is_refused_and_not_run(tmp_path, kind, nested, robot, cache_dir):
    # the payload is live: a plain pickle.loads runs it
    probe = tmp_path / "probe_marker"
    pickle.loads(pickle.dumps(_payloads(probe)[kind]))
    assert probe.exists()

    marker = tmp_path / "pwned_marker"
    payload = _payloads(marker)[kind]
    obj = {"fps": 30, "frames": payload} if nested else payload
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(obj))
    func = "system" if kind == "os.system" else "exec"
    expect_error(path, robot, cache_dir, "the pickle names", func, "refused", source=PickleSource(), fps=None)
    assert not marker.exists(), "unpickling ran the command named by the file"


@pytest.mark.parametrize("fraction", [0.5, 0.1, 0.9])
def test_truncated_pickle(tmp_path, fraction, robot, cache_dir):
    data = _need(MIMICKIT_PKL).read_bytes()
    path = tmp_path / "g1_walk_truncated.pkl"
    path.write_bytes(data[: int(len(data) * fraction)])
    expect_error(path, robot, cache_dir, "truncated or corrupt pickle", source=PickleSource(), fps=None)


def test_empty_pickle(tmp_path, robot, cache_dir):
    path = tmp_path / "empty.pkl"
    path.write_bytes(b"")
    expect_error(path, robot, cache_dir, "truncated or corrupt pickle", source=PickleSource(), fps=None)


def test_pickle_with_unknown_top_level(tmp_path, robot, cache_dir):
    path = tmp_path / "list.pkl"
    path.write_bytes(pickle.dumps([1, 2, 3]))
    expect_error(path, robot, cache_dir, "expected a dict", "list", source=PickleSource(), fps=None)


# ----------------------------------------------------------------------------------------- one error only


def test_errors_are_ufo_errors(tmp_path, rows, robot, cache_dir):
    """The CLI prints UfoError without a traceback: malformed input must never surface as a bare numpy or
    pickle exception."""
    rows[4][9] = "abc"
    path = _write_rows(tmp_path / "text.csv", rows)
    with pytest.raises(UfoError) as info:
        import_file(path, robot, source=CsvSource(), fps=30.0, control_hz=50.0, cache=MotionCache(cache_dir))
    assert type(info.value) is MotionDataError
    assert str(info.value).count(path.name) == 1


# -------------------------------------------------------------------------------------------- blank lines


def test_row_number_is_right_after_a_blank_line(tmp_path, rows, robot, cache_dir):
    """Blank lines inside the data are skipped, and rows are still counted as in the file."""
    rows[6][9] = "nan"  # file row 7 before the blank line is inserted ...
    lines = [",".join(r) for r in rows]
    lines.insert(2, "")  # ... file row 8 after it
    path = tmp_path / "blank_line.csv"
    path.write_text("\n".join(lines) + "\n")
    err = expect_error(path, robot, cache_dir, "not finite")
    assert path.read_text().splitlines()[7].split(",")[9] == "nan"
    assert err.row == 8, str(err)
