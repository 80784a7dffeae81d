"""Bad motion-data input on real files and real commands: a given frame rate never overrides the file's own,
datasets without usable clips and bad `ufo data` options are clean errors (exit 2, one message naming the
file or option and the fix, no traceback), and folders hold the same motion files for every command.

Clips are cut from the real data in `../shared/data/motions` (skipped when it is absent)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner, Result

from ufo_core.cli.main import app
from ufo_core.errors import ConfigError, MotionDataError, UfoError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary, import_file
from ufo_core.motion.manifest import Manifest
from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.motion.retarget_batch import read_sources
from ufo_core.motion.sampler import FixedRatioSampler, SamplerError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
WALK_CSV = DATA / "lafan1_g1" / "walk1_subject1.csv"  # headerless, 30 fps, states no rate
WALK_PKL = DATA / "mimickit_g1" / "g1_walk.pkl"  # MimicKit, fps = 120 in the file
WALK_NPZ = DATA / "mimickit_g1" / "g1_walk.npz"  # RobotState NPZ, fps = 120 in the file
HANDS_UP_NPZ = DATA / "g1_moves" / "npz_samples" / "B_HandsUp.npz"  # mjlab NPZ, fps = 60 in the file

pytestmark = pytest.mark.skipif(not (DATA / "index.csv").is_file(), reason=f"real motion data absent ({DATA})")


@pytest.fixture(autouse=True)
def _isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test runs in its own folder with its own motion cache, and tables are wide enough not to wrap."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("UFO_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("COLUMNS", "200")


def ufo(*args: str) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args])


def _flat(text: str) -> str:
    """Output with rich's line wrapping and panel borders undone, so a message can be matched whole."""
    return " ".join(text.replace("│", " ").split())


def clean_error(result: Result, *words: str) -> str:
    """A command that failed on bad input: exit code 2, no traceback, and a message containing `words`."""
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    message = _flat(result.output)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"
    return message


def ok(result: Result) -> str:
    assert result.exit_code == 0, result.output
    return _flat(result.output)


def _walk_rows(frames: int = 90) -> np.ndarray:
    """The first frames of a real LAFAN1 G1 walk: root xyz, quaternion xyzw, 29 joints."""
    return np.loadtxt(WALK_CSV, delimiter=",", max_rows=frames)


def _write_csv(path: Path, table: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(",".join(repr(float(v)) for v in row) + "\n" for row in table))
    return path


def timed_csv(path: Path, fps: float, frames: int = 90) -> Path:
    """A headerless CSV with a leading time column (8 + n layout): the file states `fps` itself."""
    rows = _walk_rows(frames)
    return _write_csv(path, np.concatenate([(np.arange(frames) / fps)[:, None], rows], axis=1))


def plain_csv(path: Path, frames: int = 90) -> Path:
    """A headerless CSV without a time column: it states no rate."""
    return _write_csv(path, _walk_rows(frames))


def write_manifest(path: Path, datasets: list[dict]) -> Path:
    path.write_text(yaml.safe_dump({"robot": "g1", "datasets": datasets}))
    return path


# ------------------------------------------------------------------------------- 1. the file's own rate wins


@pytest.mark.parametrize(("make", "stated", "what"), [
    (lambda d: timed_csv(d / "timed.csv", 30.0), 30.0, "time stamps give 30 fps"),
    (lambda d: shutil.copy(WALK_PKL, d / "g1_walk.pkl"), 120.0, "field 'fps' states 120 fps"),
    (lambda d: shutil.copy(WALK_NPZ, d / "g1_walk.npz"), 120.0, "field 'fps' states 120 fps"),
])
def test_given_fps_contradicting_the_file_is_refused(tmp_path, make, stated, what):
    path = Path(make(tmp_path))
    given = "60" if stated == 30.0 else "10"
    for command in ("inspect", "check"):
        clean_error(ufo("data", command, path, "--fps", given), path.name, what, f"but {given} fps was given",
                    "option --fps", "drop the given rate, or correct the file")
    # the same rate, or one within the tolerance (29.97 for 30), is fine; the table shows the file's rate
    for agreeing in (f"{stated:g}", f"{stated * 0.999:g}"):
        out = ok(ufo("data", "inspect", path, "--fps", agreeing))
        assert f"{path.name} {path.stem} {stated:g} " in out
    # without --fps the file's rate is used
    assert f"{path.stem} {stated:g} " in ok(ufo("data", "inspect", path))


def test_given_fps_is_the_rate_of_files_that_state_none(tmp_path):
    path = plain_csv(tmp_path / "plain.csv")
    assert "plain 60 90 1.48" in ok(ufo("data", "inspect", path, "--fps", "60"))
    clean_error(ufo("data", "inspect", path), "frame rate unknown", "--fps")


def test_manifest_fps_contradicting_a_file_is_refused(tmp_path, robot):
    """A dataset's `fps:` is the same fallback: it may not relabel a 120 fps pickle as 60 fps, and it still
    gives the rate of the CSVs beside an NPZ that states the same one."""
    (tmp_path / "mimic").mkdir()
    shutil.copy(WALK_PKL, tmp_path / "mimic" / "g1_walk.pkl")
    path = write_manifest(tmp_path / "m.yaml", [{"name": "mimic", "paths": ["mimic"], "fps": 60.0}])
    manifest, base = Manifest.read(path)
    with pytest.raises(MotionDataError, match="states 120 fps, but 60 fps was given") as info:
        MotionLibrary.from_manifest(manifest, base, robot, cache=None)
    assert "`fps:` of its dataset" in str(info.value)
    clean_error(ufo("data", "import", "--spec", path), "g1_walk.pkl", "120 fps", "60 fps")
    assert not (tmp_path / "manifest.yaml").exists()

    (tmp_path / "moves").mkdir()
    shutil.copy(HANDS_UP_NPZ, tmp_path / "moves" / "B_HandsUp.npz")
    plain_csv(tmp_path / "moves" / "walk.csv")
    path = write_manifest(tmp_path / "m2.yaml", [{"name": "moves", "paths": ["moves"], "fps": 60.0}])
    library = MotionLibrary.from_manifest(*Manifest.read(path), robot, cache=None)
    assert {c.clip.name: c.data.report.fps for c in library.clips} == {"B_HandsUp": 60.0, "walk": 60.0}


def test_readers_keep_the_given_rate_apart(robot):
    """Readers report the file's own rate as `fps` and the caller's as `given_fps`; validation decides."""
    for source, path in ((PickleSource(), WALK_PKL), (NpzSource(), WALK_NPZ)):
        (raw,) = source.read(path, robot.spec, fps=10.0)
        assert (raw.fps, raw.given_fps) == (120.0, 10.0)
    (raw,) = CsvSource().read(WALK_CSV, robot.spec, fps=30.0)
    assert (raw.fps, raw.given_fps) == (None, 30.0)
    with pytest.raises(MotionDataError, match="states 120 fps, but 10 fps"):
        read_sources([WALK_PKL], robot, fps=10.0)  # `ufo data retarget --fps`


def test_a_cached_import_does_not_skip_the_rate_check(tmp_path, robot):
    cache = MotionCache(tmp_path / "cache")
    _, _, clips = import_file(WALK_PKL, robot, source=PickleSource(), fps=120.0, control_hz=50.0, cache=cache)
    assert clips[0].report.fps == 120.0
    with pytest.raises(MotionDataError, match="120 fps, but 10 fps"):
        import_file(WALK_PKL, robot, source=PickleSource(), fps=10.0, control_hz=50.0, cache=cache)


# --------------------------------------------------------------------------- 2. datasets without usable clips


def test_empty_dataset_folder_in_a_manifest_is_refused(tmp_path, robot):
    """Weights a: 1, b: 0.5 with b's folder empty used to become 100 % a without a word."""
    plain_csv(tmp_path / "a" / "walk.csv")
    (tmp_path / "b").mkdir()
    path = write_manifest(tmp_path / "m.yaml", [{"name": "a", "paths": ["a"], "fps": 30.0},
                                                {"name": "b", "paths": ["b"], "weight": 0.5}])
    with pytest.raises(ConfigError) as info:
        MotionLibrary.from_manifest(*Manifest.read(path), robot, cache=None)
    assert info.value.source == str(path) and info.value.field == "datasets.b.paths"
    for word in ("dataset 'b'", str(tmp_path / "b"), "holds no motion files", ".csv", ".pickle"):
        assert word in str(info.value)
    clean_error(ufo("data", "import", "--spec", path), "m.yaml", "dataset 'b'", "holds no motion files")
    assert not (tmp_path / "manifest.yaml").exists()


def test_import_of_an_empty_folder_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    clean_error(ufo("data", "import", "empty"), "dataset 'empty'", str(tmp_path / "empty"),
                "holds no motion files", ".npz")
    assert not (tmp_path / "manifest.yaml").exists()


def test_dataset_with_every_clip_held_out_is_refused(tmp_path, robot):
    """`test_clips: ["*"]` on the only training dataset, or on the only one with a weight (the other has
    weight 0), leaves the sampler nothing, or the wrong ratio: an error at import time naming the manifest."""
    plain_csv(tmp_path / "a" / "walk.csv")
    plain_csv(tmp_path / "b" / "run.csv", frames=60)
    cases = {
        "only": [{"name": "a", "paths": ["a"], "fps": 30.0, "test_clips": ["*"]}],
        "weighted": [{"name": "a", "paths": ["a"], "fps": 30.0, "weight": 0.0},
                     {"name": "b", "paths": ["b"], "fps": 30.0, "test_clips": ["run*"]}],
    }
    for case, datasets in cases.items():
        path = write_manifest(tmp_path / f"{case}.yaml", datasets)
        held = datasets[-1]["name"]
        with pytest.raises(ConfigError) as info:
            MotionLibrary.from_manifest(*Manifest.read(path), robot, cache=None)
        assert info.value.source == str(path) and info.value.field == f"datasets.{held}.test_clips"
        clean_error(ufo("data", "import", "--spec", path), f"{case}.yaml", f"dataset '{held}'", "no training clip",
                    "Narrow test_clips", "split: test")
        assert not (tmp_path / "manifest.yaml").exists()


def test_train_reports_a_dataset_without_training_clips(tmp_path):
    """`ufo train` loads the manifest through the same library: a clean error, not the sampler's traceback."""
    plain_csv(tmp_path / "a" / "walk.csv")
    path = write_manifest(tmp_path / "m.yaml", [{"name": "a", "paths": ["a"], "fps": 30.0, "test_clips": ["*"]}])
    env = {**os.environ, "UFO_CACHE_DIR": str(tmp_path / "cache"), "COLUMNS": "200", "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-m", "ufo_core", "train", "--data", str(path), "--preset", "tiny",
                             "--num-envs", "2", "--env-steps", "64", "--backend", "mujoco", "--out", "run"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    message = _flat(result.stderr)
    assert str(path) in message and "dataset 'a'" in message and "no training clip" in message


def test_sampler_errors_are_ufo_errors():
    for clips, weights in (([], [1.0]), ([1, 1], [1.0, 0.0]), ([0], [-1.0])):
        with pytest.raises(SamplerError) as info:
            FixedRatioSampler(clips, weights, seed=0)
        assert isinstance(info.value, UfoError) and isinstance(info.value, ValueError)


# ------------------------------------------------------------------------------------ 3. `ufo data import` options


@pytest.mark.parametrize(("options", "words"), [
    (["--fps", "abc"], ["'--fps'", "'abc' is not a frame rate", "[1, 1000]"]),
    (["--fps", "0"], ["'--fps'", "'0' is not a frame rate"]),
    (["--fps", "5000"], ["'--fps'", "'5000' is not a frame rate"]),
    (["--fps", "a=abc"], ["'--fps'", "'abc' is not a frame rate"]),
    (["--weight", "a=abc"], ["'--weight'", "'abc' is not a mixture weight", "≥ 0"]),
    (["--weight", "a=-1"], ["'--weight'", "'-1' is not a mixture weight"]),
    (["--weight", "a=inf"], ["'--weight'", "'inf' is not a mixture weight"]),
    (["--weight", "a"], ["'--weight'", "expected NAME=VALUE"]),
    (["--control-hz", "0"], ["'--control-hz'", "not a control rate"]),
    (["--test-only", "a"], ["'--test-only'", "no dataset is left for training", "weight > 0"]),
    (["--weight", "a=0"], ["'--weight'", "no dataset is left for training"]),
    (["--weight", "nope=1"], ["'--weight'", "no dataset named 'nope'", "the datasets are: a"]),
    (["--test-only", "nope"], ["'--test-only'", "no dataset named 'nope'", "the datasets are: a"]),
    (["--fps", "nope=30"], ["'--fps'", "no dataset named 'nope'", "the datasets are: a"]),
])
def test_bad_import_options_are_clean_errors(tmp_path, options, words):
    plain_csv(tmp_path / "a" / "walk.csv")
    clean_error(ufo("data", "import", "a", "--fps", "30", *options), *words)
    assert not (tmp_path / "manifest.yaml").exists()


def test_import_out_is_a_folder(tmp_path):
    plain_csv(tmp_path / "a" / "walk.csv")
    (tmp_path / "out").mkdir()
    clean_error(ufo("data", "import", "a", "--fps", "30", "--out", "out"), "'--out'", "is a folder",
                "out/manifest.yaml")


def test_single_file_datasets_are_named_with_or_without_their_suffix(tmp_path):
    """`good.csv` is the dataset `good.csv`; `good` names it too while no other dataset has that stem."""
    plain_csv(tmp_path / "good.csv")
    plain_csv(tmp_path / "other.csv", frames=60)
    ok(ufo("data", "import", "good.csv", "other.csv", "--fps", "30", "--weight", "good=3",
           "--weight", "other.csv=1", "--test-only", "other"))
    datasets = {d["name"]: d for d in yaml.safe_load((tmp_path / "manifest.yaml").read_text())["datasets"]}
    assert (datasets["good.csv"]["weight"], datasets["good.csv"]["split"]) == (3.0, "train")
    assert (datasets["other.csv"]["weight"], datasets["other.csv"]["split"]) == (1.0, "test")

    shutil.copy(WALK_NPZ, tmp_path / "good.npz")
    clean_error(ufo("data", "import", "good.csv", "good.npz", "--fps", "good.csv=30", "--weight", "good=2"),
                "'--weight'", "'good' may mean any of the datasets ['good.csv', 'good.npz']", "full name")


def test_import_options_override_the_spec(tmp_path):
    """With --spec, --fps/--weight/--test-only/--control-hz are applied on top of the manifest (and name its
    datasets); the written manifest says what was imported, and its paths still resolve from --out's folder."""
    plain_csv(tmp_path / "data" / "a" / "walk.csv")
    shutil.copy(WALK_PKL, tmp_path / "data" / "mimic.pkl")
    plain_csv(tmp_path / "data" / "c" / "run.csv", frames=60)
    spec = write_manifest(tmp_path / "data" / "spec.yaml", [
        {"name": "a", "paths": ["a"], "fps": 60.0}, {"name": "mimic", "paths": ["mimic.pkl"], "weight": 0.5},
        {"name": "c", "paths": ["c"], "fps": 30.0}])
    ok(ufo("data", "import", "--spec", spec, "--fps", "a=30", "--weight", "mimic=0.25", "--test-only", "c",
           "--control-hz", "25", "--out", "out/m.yaml"))
    written, base = Manifest.read(tmp_path / "out" / "m.yaml")
    datasets = {d.name: d for d in written.datasets}
    assert datasets["a"].fps == 30.0 and datasets["mimic"].weight == 0.25 and datasets["c"].split == "test"
    assert written.control_hz == 25.0
    # at the spec's 60 fps the walk would last 1.48 s; at 30 fps, on the 25 Hz grid, 2.96 s
    assert {c.name: c.seconds for c in written.clips if c.dataset == "a"} == {"walk": pytest.approx(2.96)}
    assert datasets["a"].paths == ["../data/a"]
    assert [p.name for d in written.datasets for p in d.files(base)] == ["walk.csv", "mimic.pkl", "run.csv"]

    clean_error(ufo("data", "import", "--spec", spec, "--weight", "b=1"), "no dataset named 'b'",
                "the datasets are: a, mimic, c")
    clean_error(ufo("data", "import", "a", "--spec", spec), "give SOURCES or --spec, not both")


# --------------------------------------------------------------------------------- 4. folders and suffixes


@pytest.mark.parametrize("command", ["inspect", "check"])
def test_empty_folder_is_an_error(tmp_path, command):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no motions here\n")
    clean_error(ufo("data", command, "empty"), "empty", "holds no motion files", ".csv, .npz, .pickle, .pkl")


def test_folders_hold_the_same_motion_files_everywhere(tmp_path, robot):
    """A `.pickle` in a folder is a motion file for `ufo data inspect` as for a manifest; hidden files are not."""
    folder = tmp_path / "mimic"
    folder.mkdir()
    shutil.copy(WALK_PKL, folder / "walk.pickle")
    timed_csv(folder / "sub" / "step.csv", 30.0, frames=40)
    timed_csv(folder / ".step.partial.csv", 30.0, frames=40)
    out = ok(ufo("data", "inspect", folder))
    assert "walk.pickle walk 120" in out and "step.csv step 30" in out and "partial" not in out
    path = write_manifest(tmp_path / "m.yaml", [{"name": "mimic", "paths": ["mimic"]}])
    manifest, base = Manifest.read(path)
    assert [p.name for p in manifest.datasets[0].files(base)] == ["step.csv", "walk.pickle"]


# ------------------------------------------------------------------------- 5. where a bad rate or path comes from


def test_out_of_range_rates_name_the_option_or_field(tmp_path):
    path = plain_csv(tmp_path / "plain.csv")
    message = clean_error(ufo("data", "inspect", path, "--fps", "5000"), "'--fps'", "'5000.0' is not a frame rate")
    assert "column" not in message
    clean_error(ufo("data", "check", path, "--fps", "0.5"), "'--fps'")
    spec = write_manifest(tmp_path / "m.yaml", [{"name": "a", "paths": ["plain.csv"], "fps": 5000.0}])
    clean_error(ufo("data", "import", "--spec", spec), "m.yaml", "field 'datasets.0.fps'", "1000")


def test_missing_manifest_path_names_the_manifest(tmp_path, robot):
    path = write_manifest(tmp_path / "m.yaml", [{"name": "a", "paths": ["nowhere/*.csv"], "fps": 30.0}])
    with pytest.raises(ConfigError) as info:
        MotionLibrary.from_manifest(*Manifest.read(path), robot, cache=None)
    assert info.value.source == str(path) and info.value.field == "datasets.a.paths"
    assert "nowhere/*.csv" in str(info.value) and "matches no file" in str(info.value)
    clean_error(ufo("data", "import", "--spec", path), str(path), "nowhere/*.csv", "matches no file")
