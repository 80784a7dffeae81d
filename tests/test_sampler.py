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
from ufo_core.motion.sampler import FixedRatioSampler, SamplerError, priorities_from_errors
from ufo_core.motion.windows import cut_windows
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


def test_state_round_trip_and_mismatched_states_refused():
    sampler = FixedRatioSampler([0, 0, 1], [0.5, 0.5], seed=5)
    sampler.update_priorities([1], [4.0])
    state = sampler.state_dict()
    assert state["unit"] == "window-10s"
    again = FixedRatioSampler([0, 0, 1], [0.5, 0.5], seed=99)
    again.load_state_dict(state)
    np.testing.assert_array_equal(again.sample(100), sampler.sample(100))
    other = FixedRatioSampler([0, 0, 0, 1], [0.5, 0.5], seed=0)
    with pytest.raises(SamplerError, match="3 window priorities, this library has 4 windows"):
        other.load_state_dict(state)
    # a state from before windows (per clip, no unit) of another size says so
    old = {"priorities": state["priorities"], "rng": state["rng"]}
    with pytest.raises(SamplerError, match="drew whole clips"):
        other.load_state_dict(old)
    again.load_state_dict(old)  # same size: one window per clip, the priorities mean the same


# ---------------------------------------------------------------------------------------------- 10 s windows


def reference_windows(n: int, fps: float) -> list[tuple[int, int]]:
    """The reference's cut (dossier 5.4): windows of round(10·fps) frames, stride the same, a tail of at least
    round(1·fps) frames kept, a motion shorter than a window but at least 1 s long kept whole."""
    size, tail = round(10 * fps), round(fps)
    if n < size:
        return [(0, n)] if n >= tail else []
    out = [(s, size) for s in range(0, n - size + 1, size)]
    rest = n - len(out) * size
    return out + ([(len(out) * size, rest)] if rest >= tail else [])


@pytest.mark.parametrize("fps", [30.0, 50.0, 60.0])
def test_windows_are_the_references_10_s_cuts(fps):
    lengths = [round(fps), round(fps) + 1, 299, 300, 301, 500, 549, 550, 1234, 1249, 1250, 3001, 13066]
    win = cut_windows(lengths, [fps] * len(lengths))
    for c, n in enumerate(lengths):
        mine = [(int(s), int(k)) for s, k in zip(win.start[win.clip == c], win.length[win.clip == c], strict=True)]
        assert mine == reference_windows(n, fps), (fps, n)
    # clips shorter than 1 s, which the reference dropped, are one window here
    short = cut_windows([2, round(fps) - 1], [fps, fps])
    assert short.clip.tolist() == [0, 1] and short.length.tolist() == [2, round(fps) - 1]


WINDOW_CLIPS = (("a", 1250), ("a", 500), ("a", 150), ("b", 1040))  # 50 Hz: 25 s, 10 s, 3 s, 20.8 s
#: their windows as (clip, start, length): 25 s → 10 + 10 + 5 s; 20.8 s → 10 + 10 s (the 0.8 s tail is dropped)
EXPECTED_WINDOWS = [(0, 0, 500), (0, 500, 500), (0, 1000, 250), (1, 0, 500), (2, 0, 150), (3, 0, 500),
                    (3, 500, 500)]


@pytest.fixture(scope="module")
def window_library(robot):
    """Clips without kinematics (never simulated beyond a reset): root x = clip index / 1 and second joint =
    clip index / 100, first joint = frame / 10⁴, so that a reset state or an expert observation tells which frame
    of which clip it came from."""
    from ufo_core.motion.cache import ImportedClip
    from ufo_core.motion.clip import MotionClip
    from ufo_core.motion.kinematics import BodyTrajectory
    from ufo_core.motion.library import LibraryClip
    from ufo_core.motion.validate import ClipReport
    from ufo_core.motion.velocity import ClipVelocities

    n_joints, n_bodies = robot.spec.num_joints, len(robot.body_names)
    clips = []
    for c, (dataset, frames) in enumerate(WINDOW_CLIPS):
        root_pos = np.tile([float(c), 0.0, 0.79], (frames, 1))
        joint_pos = np.tile(np.asarray(robot.spec.default_pos, dtype=float), (frames, 1))
        joint_pos[:, 0] = np.arange(frames) / 1e4
        joint_pos[:, 1] = c / 100
        clip = MotionClip(name=f"clip{c}", source="<test>", fps=50.0, root_pos=root_pos,
                          root_quat=np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1)), joint_pos=joint_pos)
        body_quat = np.zeros((frames, n_bodies, 4), dtype=np.float32)
        body_quat[..., 0] = 1.0
        zeros = np.zeros((frames, n_bodies, 3), dtype=np.float32)
        data = ImportedClip(clip=clip, bodies=BodyTrajectory(pos=zeros, quat=body_quat, foot_z=np.zeros((frames, 2))),
                            velocities=ClipVelocities(root_lin=np.zeros((frames, 3)), root_ang=np.zeros((frames, 3)),
                                                      joint=np.zeros((frames, n_joints)), body_lin=zeros,
                                                      body_ang=zeros),
                            report=ClipReport(frames=frames, fps=50.0, seconds=(frames - 1) / 50.0,
                                              limit_violation_pct=0.0, worst_joint=None, worst_joint_pct=0.0))
        clips.append(LibraryClip(dataset=dataset, split="train", file="<test>", sha256="", cache_key="", data=data))
    return MotionLibrary(robot, 50.0, clips, {"a": 0.8, "b": 0.2})


def window_of(clip: np.ndarray, frame: np.ndarray) -> np.ndarray:
    out = np.full(clip.shape, -1)
    for w, (c, start, length) in enumerate(EXPECTED_WINDOWS):
        out[(clip == c) & (frame >= start) & (frame < start + length)] = w
    return out


def expected_window_probabilities(priorities: np.ndarray) -> np.ndarray:
    """The reference's p_w = w_d · π_w / Σ_{w' in d} π_w' over windows (not clips, not durations)."""
    a, b = priorities[:5], priorities[5:]
    return np.concatenate([0.8 * a / a.sum(), 0.2 * b / b.sum()])


def test_library_sampler_counts_windows(window_library):
    win = window_library.windows(window_library.split("train"))
    assert list(zip(win.clip.tolist(), win.start.tolist(), win.length.tolist(), strict=True)) == EXPECTED_WINDOWS
    sampler = window_library.train_sampler(seed=0)
    np.testing.assert_allclose(sampler.probabilities(), expected_window_probabilities(np.ones(7)))


def test_resets_draw_windows_by_priority_then_a_uniform_frame(robot, sim, window_library):
    """Reset frames over many draws: each window as often as w_d · π_w / Σπ in its dataset says (so the 25 s clip
    gets 3/5 of dataset a, not its 25/38 of a's seconds, as in the reference), the dataset ratio 0.8 / 0.2 holds
    whatever the priorities, frames are uniform inside each window, and a dropped tail is never drawn."""
    from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
    from ufo_core.env.humanoid import HumanoidEnv

    worlds, rounds = 500, 8  # a reset of 500 worlds takes ≈ 0.9 s on the CPU backend
    cfg = EnvConfig(num_envs=worlds, backend="mujoco", threads=2, noise=ObservationNoise(enabled=False),
                    domain_rand=DomainRandomization.off(), lie_down_prob=0.0, seed=3)
    env = HumanoidEnv(robot, cfg, window_library, sim=sim)
    priorities = np.array([1.0, 3.0, 1.0, 1.0, 1.0, 2.0, 1.0])
    env.sampler.update_priorities(np.arange(7), priorities)
    clips, frames = [], []
    for _ in range(rounds):
        env.reset()
        qpos = env.backend.state().qpos.double().numpy()
        clips.append(np.rint(qpos[:, 0]).astype(int))
        frames.append(np.rint(qpos[:, env.qpos_addr.numpy()[0]] * 1e4).astype(int))
    clip, frame = np.concatenate(clips), np.concatenate(frames)
    n = clip.size
    window = window_of(clip, frame)
    assert np.all(window >= 0), "a frame outside every window (e.g. the dropped tail of clip 3)"
    assert not np.any((clip == 3) & (frame >= 1000))
    probs = expected_window_probabilities(priorities)
    counts = np.bincount(window, minlength=7)
    assert stats.chisquare(counts, probs * n).pvalue > 1e-3, (counts / n, probs)
    assert _within(np.mean(np.isin(clip, [0, 1, 2])), 0.8, n)
    in_a = np.isin(clip, [0, 1, 2])
    assert _within(np.mean(clip[in_a] == 0), 5 / 7, int(in_a.sum()))  # windows (1 + 3 + 1 of 7), not 25/38 s
    for w, (_, start, length) in enumerate(EXPECTED_WINDOWS):
        offsets = frame[window == w] - start
        bins = np.bincount(offsets * 5 // length, minlength=5)  # fifths of the window: uniform
        assert stats.chisquare(bins).pvalue > 1e-3, (w, bins)


def test_expert_runs_stay_inside_their_window_and_follow_the_sampler(robot, sim, window_library):
    """Expert runs (the discriminator's and expert latents' data): windows drawn with the sampler's
    probabilities, so the dataset ratio holds for expert data too, and each run inside one window."""
    from ufo_core.env.config import DomainRandomization, EnvConfig
    from ufo_core.env.humanoid import HumanoidEnv
    from ufo_core.train.expert import ExpertMotions

    env = HumanoidEnv(robot, EnvConfig(num_envs=1, backend="mujoco", threads=1,
                                       domain_rand=DomainRandomization.off()), window_library, sim=sim)
    priorities = np.array([2.0, 1.0, 1.0, 4.0, 1.0, 1.0, 3.0])
    env.sampler.update_priorities(np.arange(7), priorities)
    n, length = 10_000, 9
    state = ExpertMotions(env, seed=1).windows(n, length)["state"].double().numpy()
    default = env.default_pos.double().numpy()  # the state holds joints relative to the nominal default pose
    frame = np.rint((state[..., 0] + default[0]) * 1e4).astype(int)
    clip = np.rint((state[..., 1] + default[1]) * 100).astype(int)
    np.testing.assert_array_equal(np.diff(frame, axis=1), 1)  # consecutive frames of one clip
    assert np.all(clip == clip[:, :1])
    first, last = window_of(clip[:, 0], frame[:, 0]), window_of(clip[:, -1], frame[:, -1])
    assert np.all(first >= 0) and np.array_equal(first, last)  # inside one window from start to end
    counts = np.bincount(first, minlength=7)
    assert stats.chisquare(counts, expected_window_probabilities(priorities) * n).pvalue > 1e-3
    assert _within(np.mean(clip[:, 0] <= 2), 0.8, n)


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
