"""Goal-pose selection on real G1 clips (g1_moves from ../shared, or the synthesised default motions when that
is absent): the velocity thresholds against finite differences computed here, determinism, diversity against
random subsets, and the JSON file's round trip and error messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from ufo_core.errors import ConfigError, FormatVersionError
from ufo_core.eval.goals import (
    GoalSelection,
    farthest_points,
    goal_joint_positions,
    load_goals,
    save_goals,
    select_goals,
    stable_frames,
)
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest

G1_MOVES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions" / "g1_moves"
KARATE = [f"karate/M_ShortMove{i}.csv" for i in range(12, 17)] + ["bonus/B_HandsUp.csv", "bonus/B_Fence2.csv"]
DANCE = [f"dance/J_ShortDance{i}.csv" for i in ("13_SingleLadies", "15_Nineties", "16_JazzWalk")]


@pytest.fixture(scope="module")
def motions(robot, tmp_path_factory) -> tuple[MotionLibrary, GoalSelection]:
    """Ten short g1_moves clips (two datasets, one held out) and the default 21 goals; or, without ../shared,
    the six synthesised clips, whose still frames are only a few distinct poses (standing, arms raised)."""
    if not all((G1_MOVES / p).is_file() for p in KARATE + DANCE):
        return MotionLibrary.synthetic(robot), GoalSelection(count=5, max_per_clip=None)
    manifest = Manifest(robot="g1", datasets=[DatasetEntry(name="karate", paths=KARATE, fps=60.0),
                                              DatasetEntry(name="dance", paths=DANCE, fps=60.0, split="test")])
    cache = MotionCache(tmp_path_factory.mktemp("goal-cache"))
    return MotionLibrary.from_manifest(manifest, G1_MOVES, robot, cache=cache), GoalSelection()


def central_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """Velocity per frame: (x[t+1] − x[t−1]) / 2dt inside, one-sided at the two ends."""
    v = np.empty_like(x)
    v[1:-1] = (x[2:] - x[:-2]) / (2 * dt)
    v[0], v[-1] = (x[1] - x[0]) / dt, (x[-1] - x[-2]) / dt
    return v


def angular_speed(quat_wxyz: np.ndarray, dt: float) -> np.ndarray:
    """|ω| per frame from the rotation between neighbouring frames (a different route than the library's)."""
    r = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]])
    w = np.empty(len(r))
    w[1:-1] = np.linalg.norm((r[2:] * r[:-2].inv()).as_rotvec(), axis=-1) / (2 * dt)
    w[0] = np.linalg.norm((r[1] * r[0].inv()).as_rotvec()) / dt
    w[-1] = np.linalg.norm((r[-1] * r[-2].inv()).as_rotvec()) / dt
    return w


def test_selected_frames_are_still(motions):
    library, sel = motions
    goals = select_goals(library.clips, sel)
    assert len(goals) == sel.count
    by_name = {c.clip.name: c for c in library.clips}
    for g in goals:
        source = by_name[g.clip]
        clip = source.clip
        assert (g.dataset, g.split, g.fps) == (source.dataset, source.split, clip.fps)
        assert g.joint_pos == clip.joint_pos[g.frame].tolist()
        assert g.root_height == clip.root_pos[g.frame, 2] and g.root_quat == clip.root_quat[g.frame].tolist()
        half = round(sel.hold_s * clip.fps / 2)
        window = slice(max(g.frame - half, 0), g.frame + half + 1)
        joint = np.abs(central_difference(clip.joint_pos, clip.dt)[window]).max()
        root = np.linalg.norm(central_difference(clip.root_pos, clip.dt)[window], axis=-1).max()
        spin = angular_speed(clip.root_quat, clip.dt)[window].max()
        assert joint <= sel.max_joint_speed + 1e-9 and joint == pytest.approx(g.joint_speed, rel=1e-9)
        assert root <= sel.max_root_speed + 1e-9 and root == pytest.approx(g.root_speed, rel=1e-9)
        assert spin <= sel.max_root_angular_speed * 1.01 and spin == pytest.approx(g.root_angular_speed, rel=0.01)
    if not library.clips[0].clip.synthetic:
        assert max(sum(g.clip == name for g in goals) for name in by_name) <= sel.max_per_clip
        assert {g.split for g in goals} == {"train", "test"}  # both datasets contribute


def test_selection_is_deterministic(motions):
    library, sel = motions
    first = select_goals(library.clips, sel)
    assert select_goals(list(library.clips), sel) == first
    # the picking order is the greedy one: a shorter list is a prefix of a longer one
    fewer = select_goals(library.clips, sel.model_copy(update={"count": sel.count - 2}))
    assert fewer == first[: sel.count - 2]


def test_selection_is_more_spread_than_random_subsets(motions):
    library, sel = motions
    goals = goal_joint_positions(select_goals(library.clips, sel))
    candidates = np.concatenate([c.clip.joint_pos[stable_frames(c.clip, sel)] for c in library.clips])
    rng = np.random.default_rng(0)
    random_min, random_mean = [], []
    for _ in range(200):
        d = pdist(candidates[rng.choice(len(candidates), sel.count, replace=False)])
        random_min.append(d.min())
        random_mean.append(d.mean())
    d = pdist(goals)
    assert d.min() > np.percentile(random_min, 95)
    assert d.mean() > np.mean(random_mean)


def test_farthest_points_on_a_line():
    points = np.arange(11.0)[:, None]
    assert farthest_points(points, 4) == [0, 10, 5, 2]  # ties go to the lower index
    groups = np.array([0] * 6 + [1] * 5)
    assert farthest_points(points, 4, groups=groups, max_per_group=1) == [0, 10]


def test_hold_window_rejects_a_turning_point():
    """An oscillating joint is still only for an instant at each reversal; the window sees through that."""
    t = np.arange(201) / 50.0
    joints = np.zeros((201, 29))
    joints[:, 0] = 0.5 * np.sin(2 * np.pi * 0.5 * t)  # peak speed 1.57 rad/s, reversals at t = 0.5, 1.5, ...
    joints[150:, 0] = joints[150, 0]  # held from t = 3 s
    clip = MotionClip(name="swing", source="test", fps=50.0, root_pos=np.zeros((201, 3)),
                      root_quat=np.tile([1.0, 0, 0, 0], (201, 1)), joint_pos=joints)
    instant = stable_frames(clip, GoalSelection(hold_s=0.0))
    held = stable_frames(clip, GoalSelection(hold_s=0.2))
    assert {25, 75, 125} <= set(instant.tolist())  # reversals pass without a window ...
    assert held.min() > 150 and set(held.tolist()) <= set(instant.tolist())  # ... but not with one
    assert held.tolist() == list(range(held.min(), 201))


def test_too_few_still_frames_is_a_clear_error(motions):
    library, _ = motions
    with pytest.raises(ValueError, match=r"frames of \d+ clips are still enough.*asked for 21"):
        select_goals(library.clips, GoalSelection(max_joint_speed=1e-9))
    with pytest.raises(ValueError, match="raise max_per_clip"):
        select_goals(library.clips[:1], GoalSelection(count=3, max_per_clip=2))


def test_json_round_trip(motions, tmp_path):
    library, sel = motions
    goals = select_goals(library.clips, sel)
    path = save_goals(tmp_path / "run" / "goals.json", goals, sel)
    data = json.loads(path.read_text())
    assert (data["format"], data["format_version"], data["selection"]["count"]) == ("goal-poses", 1, sel.count)
    loaded = load_goals(path)
    assert loaded == goals
    np.testing.assert_array_equal(goal_joint_positions(loaded), goal_joint_positions(goals))
    assert load_goals(save_goals(tmp_path / "bare.json", goals)) == goals  # no selection recorded


@pytest.fixture
def saved(motions, tmp_path) -> tuple[Path, dict]:
    library, _ = motions
    path = save_goals(tmp_path / "goals.json", select_goals(library.clips, GoalSelection(count=3)))
    return path, json.loads(path.read_text())


def rewrite(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: d["goals"][1].pop("frame"), "goals.1.frame"),
    (lambda d: d["goals"][0].update(frame=3.0), "goals.0.frame"),
    (lambda d: d["goals"][2].update(root_height=float("nan")), "goals.2.root_height"),
    (lambda d: d["goals"][0]["root_quat"].pop(), "goals.0.root_quat"),
    (lambda d: d["goals"][1]["joint_pos"].pop(), "goals.1.joint_pos"),
    (lambda d: d["goals"][0].update(colour="red"), "goals.0.colour"),
    (lambda d: d.update(goals=[]), "goals"),
    (lambda d: d.update(selection={"count": 0}), "selection.count"),
])
def test_malformed_fields_are_named(saved, edit, field):
    path, data = saved
    edit(data)
    with pytest.raises(ConfigError) as info:
        load_goals(rewrite(path, data))
    assert info.value.field == field and str(path) in str(info.value)


def test_malformed_files(saved, tmp_path):
    path, data = saved
    with pytest.raises(ConfigError, match="cannot read goal file"):
        load_goals(tmp_path / "missing.json")
    path.write_text('{"goals": [')
    with pytest.raises(ConfigError, match="not valid JSON") as info:
        load_goals(path)
    assert str(path) in str(info.value)
    path.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="JSON object"):
        load_goals(path)
    with pytest.raises(FormatVersionError, match="expected a ufo 'goal-poses' file"):
        load_goals(rewrite(path, {**data, "format": "manifest"}))
    with pytest.raises(FormatVersionError, match="format version 2"):
        load_goals(rewrite(path, {**data, "format_version": 2}))
