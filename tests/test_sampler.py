"""FixedRatioSampler (dataset ratio fixed, priorities only within a dataset) and the data manifest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from ufo_core import __version__
from ufo_core.errors import ConfigError, FormatVersionError
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import ClipRecord, DatasetEntry, Manifest
from ufo_core.motion.sampler import FixedRatioSampler, priorities_from_errors
from ufo_core.registry import get_registry

DRAWS = 200_000


def _within(share: float, p: float, n: int, k: float = 3.0) -> bool:
    return abs(share - p) < k * np.sqrt(p * (1 - p) / n)


# ---------------------------------------------------------------------------------------------- sampler


def test_registered_as_fixed_ratio():
    assert get_registry().sampler("fixed-ratio") is FixedRatioSampler


def test_dataset_ratio_over_many_draws():
    clip_dataset = [0] * 10 + [1] * 3
    sampler = FixedRatioSampler(clip_dataset, [0.95, 0.05], seed=1)
    draws = sampler.sample(DRAWS)
    assert draws.shape == (DRAWS,) and draws.min() >= 0 and draws.max() < 13
    share_a = np.mean(np.asarray(clip_dataset)[draws] == 0)
    assert _within(share_a, 0.95, DRAWS), share_a


def test_priorities_change_clip_frequencies_but_not_the_dataset_ratio():
    clip_dataset = np.array([0] * 10 + [1] * 3)
    sampler = FixedRatioSampler(clip_dataset, [0.95, 0.05], seed=2)
    sampler.update_priorities(np.array([0]), np.array([10.0]))
    draws = sampler.sample(DRAWS)
    in_a = clip_dataset[draws] == 0
    assert _within(in_a.mean(), 0.95, DRAWS), in_a.mean()
    expected = 10.0 / (10.0 + 9.0)  # π / Σπ inside A
    share_in_a = np.mean(draws[in_a] == 0)
    assert _within(share_in_a, expected, int(in_a.sum())), share_in_a
    # the other clips of A share the rest equally, B is untouched
    others = np.bincount(draws[in_a], minlength=10)[1:] / in_a.sum()
    np.testing.assert_allclose(others, (1 - expected) / 9, atol=4 * np.sqrt(0.05 * 0.95 / in_a.sum()))
    b = draws[~in_a]
    assert _within(np.mean(b == 10), 1 / 3, b.size)
    np.testing.assert_allclose(sampler.probabilities()[:10].sum(), 0.95)
    np.testing.assert_allclose(sampler.probabilities()[0], 0.95 * expected)


def test_dataset_without_clips_gets_weight_zero():
    sampler = FixedRatioSampler([0, 0, 2, 2, 2], [0.5, 0.3, 0.2], seed=3)
    np.testing.assert_allclose(sampler.dataset_weights, [0.5 / 0.7, 0.0, 0.2 / 0.7])
    probs = sampler.probabilities()
    np.testing.assert_allclose(probs, [0.25 / 0.7] * 2 + [0.2 / 2.1] * 3)
    draws = sampler.sample(DRAWS)
    assert _within(np.mean(draws >= 2), 0.2 / 0.7, DRAWS)


def test_deterministic_per_seed():
    args = ([0, 0, 0, 1, 1, 2], [0.5, 0.3, 0.2])
    a, b, c = (FixedRatioSampler(*args, seed=s) for s in (7, 7, 8))
    for n in (1, 1000, 37):
        np.testing.assert_array_equal(a.sample(n), b.sample(n))
    ref = b.sample(1000)
    np.testing.assert_array_equal(a.sample(1000), ref)
    assert not np.array_equal(ref, c.sample(1000))
    # priority updates keep two same-seed samplers in step
    a.update_priorities([1, 4], [3.0, 0.5])
    b.update_priorities([1, 4], [3.0, 0.5])
    np.testing.assert_array_equal(a.sample(500), b.sample(500))


def test_probabilities_sum_to_one_and_match_frequencies():
    clip_dataset = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2])
    sampler = FixedRatioSampler(clip_dataset, [2.0, 1.0, 1.0], seed=4)
    sampler.update_priorities(np.arange(9), np.array([1.0, 2.0, 4.0, 0.5, 1.0, 3.0, 1.0, 1.0, 8.0]))
    probs = sampler.probabilities()
    assert probs.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(probs[[0, 1, 2, 3]], 0.5 * np.array([1, 2, 4, 0.5]) / 7.5)
    np.testing.assert_allclose(probs[[4, 5]], [0.25 / 4, 0.75 / 4])
    counts = np.bincount(sampler.sample(DRAWS), minlength=9)
    freq = counts / DRAWS
    z = (freq - probs) / np.sqrt(probs * (1 - probs) / DRAWS)
    assert np.abs(z).max() < 4, z
    assert stats.chisquare(counts, probs * DRAWS).pvalue > 1e-3


@pytest.mark.parametrize("weights", [[-0.1, 1.0], [np.nan, 1.0], [np.inf, 1.0], [[0.5, 0.5]], [0.0, 0.0]])
def test_invalid_dataset_weights(weights):
    with pytest.raises(ValueError):
        FixedRatioSampler([0, 1], weights, seed=0)


@pytest.mark.parametrize(("clips", "weights"), [([], [1.0]), ([0, 2], [0.5, 0.5]), ([-1, 0], [0.5, 0.5]),
                                                ([1, 1], [1.0, 0.0])])
def test_invalid_clip_membership(clips, weights):
    with pytest.raises(ValueError):
        FixedRatioSampler(clips, weights, seed=0)


@pytest.mark.parametrize("priority", [0.0, -1.0, np.nan, np.inf])
def test_invalid_priorities(priority):
    sampler = FixedRatioSampler([0, 0, 1], [0.5, 0.5], seed=0)
    before = sampler.probabilities()
    with pytest.raises(ValueError):
        sampler.update_priorities([0, 1], [1.0, priority])
    np.testing.assert_array_equal(sampler.probabilities(), before)


def test_priorities_from_errors():
    errors = np.linspace(-1.0, 3.0, 41)
    np.testing.assert_allclose(priorities_from_errors(errors), 2.0 ** (2.0 * np.clip(errors, 0.5, 2.0)))
    np.testing.assert_allclose(priorities_from_errors([0.0, 0.5, 1.0, 2.0, 5.0]), [2.0, 2.0, 4.0, 16.0, 16.0])
    np.testing.assert_allclose(priorities_from_errors([0.0, 1.0, 9.0], low=0.2, high=3.0, scale=1.0),
                               [2 ** 0.2, 2.0, 8.0])


# ---------------------------------------------------------------------------------------------- manifest


def _manifest(**overrides) -> Manifest:
    data = {"robot": "g1", "control_hz": 50.0, "ufo_version": __version__, "datasets": [
        DatasetEntry(name="lafan1", paths=["lafan1/*.csv"], fps=30.0, weight=0.95, test_clips=["*subject5"]),
        DatasetEntry(name="cartwheel", paths=["mimickit/g1_cartwheel.pkl"], format="pkl", weight=0.05),
        DatasetEntry(name="g1_moves", paths=["g1_moves"], fps=60.0, split="test"),
    ]}
    return Manifest(**{**data, **overrides})


def test_manifest_yaml_round_trip(tmp_path):
    record = ClipRecord(dataset="lafan1", name="walk1_subject1", file="lafan1/walk1_subject1.csv",
                        sha256="ab" * 32, cache_key="cd" * 32, frames=13066, seconds=261.3, split="train",
                        limit_violation_pct=0.0, lowest_foot_z_median=0.005)
    manifest = _manifest(clips=[record])
    path = manifest.write(tmp_path / "sub" / "manifest.yaml")
    raw = yaml.safe_load(path.read_text())
    assert raw["format"] == "manifest" and raw["format_version"] == 1 and raw["ufo_version"] == __version__
    assert not list(path.parent.glob(".*.partial*"))
    again, base = Manifest.read(path)
    assert again == manifest
    assert base == path.parent.resolve()
    assert again.train_weights() == pytest.approx({"lafan1": 0.95, "cartwheel": 0.05})


def test_manifest_paths_are_relative_to_its_folder(tmp_path, monkeypatch):
    root = tmp_path / "project"
    for rel in ("lafan1/walk1_subject1.csv", "lafan1/run1_subject5.csv", "lafan1/notes.txt",
                "mimickit/g1_cartwheel.pkl", "g1_moves/dance/a.csv", "g1_moves/karate/b.csv",
                "g1_moves/.hidden.csv"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text("0\n")
    path = _manifest().write(root / "manifest.yaml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    manifest, base = Manifest.read(Path("..") / "project" / "manifest.yaml")
    assert base == root.resolve()
    files = {d.name: [p.resolve().relative_to(base).as_posix() for p in d.files(base)]
             for d in manifest.datasets}
    assert files == {"lafan1": ["lafan1/run1_subject5.csv", "lafan1/walk1_subject1.csv"],
                     "cartwheel": ["mimickit/g1_cartwheel.pkl"],
                     "g1_moves": ["g1_moves/dance/a.csv", "g1_moves/karate/b.csv"]}
    assert path.is_file()
    missing = DatasetEntry(name="gone", paths=["nowhere/*.csv"])
    with pytest.raises(ConfigError) as info:
        missing.files(base)
    assert info.value.field == "datasets.gone.paths" and "nowhere/*.csv" in str(info.value)


def test_split_test_and_test_clip_patterns():
    train = DatasetEntry(name="lafan1", paths=["x"], test_clips=["*subject5", "walk1_*"])
    assert train.split_of("run1_subject2") == "train"
    assert train.split_of("run1_subject5") == "test"
    assert train.split_of("walk1_subject2") == "test"
    assert train.split_of("walk2_subject1") == "train"
    held_out = DatasetEntry(name="g1_moves", paths=["x"], split="test")
    assert held_out.split_of("anything") == "test"
    assert _manifest().train_weights() == pytest.approx({"lafan1": 0.95, "cartwheel": 0.05})


def test_library_splits_and_sampler_follow_the_manifest(tmp_path):
    """End to end on tiny synthetic CSVs: test_clips and split: test decide each clip's split; the train
    sampler covers only training clips, at the manifest's ratio."""
    from ufo_robots.g1 import g1_spec

    from ufo_core.robot.model import RobotModel

    robot = RobotModel.load(g1_spec())
    row = np.concatenate([[0.0, 0.0, 0.79, 0.0, 0.0, 0.0, 1.0], robot.spec.default_pos])
    files = ("a/walk1_subject1.csv", "a/run1_subject5.csv", "a/jump_subject2.csv", "b/dance.csv",
             "c/kick.csv")
    # different bytes per file (see test_identical_files_keep_their_own_names)
    for i, rel in enumerate(files):
        table = np.tile(row, (12, 1))
        table[:, 7:] += 0.001 * (i + 1) * np.arange(12)[:, None]
        text = "".join(",".join(repr(float(v)) for v in r) + "\n" for r in table)
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    manifest = Manifest(robot="g1", datasets=[
        DatasetEntry(name="a", paths=["a/*.csv"], fps=30.0, weight=0.9, test_clips=["*subject5"]),
        DatasetEntry(name="b", paths=["b"], fps=30.0, weight=0.1),
        DatasetEntry(name="c", paths=["c/kick.csv"], fps=30.0, split="test"),
    ])
    library = MotionLibrary.from_manifest(manifest, tmp_path, robot, cache=MotionCache(tmp_path / "cache"))
    assert sorted(c.clip.name for c in library.split("test")) == ["kick", "run1_subject5"]
    train = library.split("train")
    assert [c.clip.name for c in train] == ["jump_subject2", "walk1_subject1", "dance"]
    sampler = library.train_sampler(seed=0)
    np.testing.assert_allclose(sampler.probabilities(), [0.45, 0.45, 0.1])


def test_duplicate_dataset_names_refused():
    data = {"robot": "g1", "datasets": [{"name": "a", "paths": ["x"]}, {"name": "a", "paths": ["y"]}]}
    with pytest.raises(ConfigError, match="unique"):
        Manifest.from_data(data, source="m.yaml")


@pytest.mark.parametrize(("data", "field"), [
    ({"robot": "g1", "datasets": [{"name": "a", "paths": ["x"], "wieght": 1.0}]}, "datasets.0.wieght"),
    ({"robot": "g1", "colour": "red", "datasets": [{"name": "a", "paths": ["x"]}]}, "colour"),
])
def test_unknown_key_refused_with_field_named(tmp_path, data, field):
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        Manifest.read(path)
    assert info.value.field == field
    assert field in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(("header", "words"), [
    ({"format_version": 2}, ["format version 2", "reads version 1"]),
    ({"format": "motion-cache"}, ["expected a ufo 'manifest' file"]),
])
def test_wrong_format_version_refused(tmp_path, header, words):
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump({**header, "robot": "g1", "datasets": [{"name": "a", "paths": ["x"]}]}))
    with pytest.raises(FormatVersionError) as info:
        Manifest.read(path)
    for word in [str(path), *words]:
        assert word in str(info.value)


def test_manifest_without_a_training_dataset_refused():
    with pytest.raises(ConfigError, match="no training dataset"):
        Manifest.from_data({"robot": "g1", "datasets": [{"name": "a", "paths": ["x"], "split": "test"}]})
