"""Goal poses for zero-shot goal reaching: a reproducible pick of N stable, diverse frames from a motion set.

The paper evaluates goal reaching on 21 poses picked by hand from LAFAN1 (dossier 4.3). Picking by hand does not
carry over to another robot or dataset, so ufo picks by rule, in two steps, on clips at the control rate:

1. **Stable candidates.** A frame qualifies when, at it and at every frame within ``hold_s / 2`` seconds either
   side (the window is cut at the clip's ends), every joint speed |q̇_j| is at most ``max_joint_speed``, the root
   speed at most ``max_root_speed`` and the root's angular speed at most ``max_root_angular_speed``. Velocities
   are the clip's own finite differences (`MotionClip.joint_vel`, `root_lin_vel`, `root_ang_vel`: central
   differences, the same ones the environment resets with). Near-zero velocity means a pose the robot can be
   asked to *hold*: the goal latent is inferred from a static observation (the reference builds it with every
   velocity multiplied by 0), so a frame caught mid-swing would be a goal that contradicts its own motion. The
   window rejects the instants where a motion merely reverses (the top of a jump, the end of an arm swing),
   whose velocity passes through zero without the pose being held. Stillness is kinematic only: balance and
   contacts are not checked.
2. **Diverse selection.** Greedy farthest-point sampling in joint space (Euclidean, radians): start from the
   candidate farthest from the candidates' mean, then repeatedly add the candidate whose distance to its
   nearest already chosen pose is largest, taking at most ``max_per_clip`` frames from one clip. Still frames
   cluster (a standing clip gives hundreds of near-identical ones); farthest-point sampling spreads the set
   over the poses the data covers and approximates the most spread-out subset within a factor of 2. It has no
   randomness (ties go to the earlier clip and frame), so the same library gives the same goals, and the
   goals come in the order they were picked: any prefix is itself a spread-out set.

The goals are written next to a run as JSON (`save_goals`) so an evaluation can be repeated on exactly the same
poses, and read back identically by `load_goals`, which names the file and the field of any malformed entry.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from ufo_core import __version__
from ufo_core.config import StrictModel, atomic_write_text
from ufo_core.errors import ConfigError, FormatVersionError
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.library import LibraryClip

#: The ``format`` header of a goal file and the layout version this module reads and writes.
GOALS_FORMAT = "goal-poses"
GOALS_FORMAT_VERSION = 1

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class GoalSelection(StrictModel):
    """Parameters of the procedure (module docstring); speeds in rad/s and m/s, `hold_s` in seconds."""

    count: int = Field(default=21, ge=1)
    max_joint_speed: float = Field(default=0.3, gt=0, allow_inf_nan=False)
    max_root_speed: float = Field(default=0.1, gt=0, allow_inf_nan=False)
    max_root_angular_speed: float = Field(default=0.3, gt=0, allow_inf_nan=False)
    hold_s: float = Field(default=0.2, ge=0, allow_inf_nan=False)
    max_per_clip: int | None = Field(default=4, ge=1)


class GoalPose(StrictModel):
    """One goal: where it comes from (clip, dataset, split, frame at `fps`) and the pose itself.

    The speeds are the largest over the hold window, recorded to show the frame passed the thresholds.
    """

    clip: str
    dataset: str
    split: str
    frame: int = Field(ge=0)
    fps: float = Field(gt=0, allow_inf_nan=False)
    joint_pos: list[Finite] = Field(min_length=1)
    root_height: Finite
    root_quat: list[Finite] = Field(min_length=4, max_length=4)  # w, x, y, z
    joint_speed: NonNegative
    root_speed: NonNegative
    root_angular_speed: NonNegative


class GoalFile(StrictModel):
    """The JSON layout: a header, the selection parameters (None when goals were made otherwise), the goals."""

    format: Literal["goal-poses"]
    format_version: int
    ufo_version: str
    selection: GoalSelection | None
    goals: list[GoalPose] = Field(min_length=1)


# ---------------------------------------------------------------------------------------------- selection


def hold_speeds(clip: MotionClip, hold_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame, the largest joint speed, root speed and root angular speed within ±hold_s/2 of it."""
    half = round(hold_s * clip.fps / 2)
    return (_window_max(np.abs(clip.joint_vel()).max(-1), half),
            _window_max(np.linalg.norm(clip.root_lin_vel(), axis=-1), half),
            _window_max(np.linalg.norm(clip.root_ang_vel(), axis=-1), half))


def _window_max(x: np.ndarray, half: int) -> np.ndarray:
    if half == 0:
        return x
    padded = np.pad(x, half, mode="edge")  # a repeated end value leaves the window maximum unchanged
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).max(-1)


def stable_frames(clip: MotionClip, selection: GoalSelection) -> np.ndarray:
    """Indices of the frames that pass step 1 of the procedure."""
    joint, root, angular = hold_speeds(clip, selection.hold_s)
    ok = ((joint <= selection.max_joint_speed) & (root <= selection.max_root_speed)
          & (angular <= selection.max_root_angular_speed))
    return np.flatnonzero(ok)


def select_goals(clips: Sequence[LibraryClip], selection: GoalSelection | None = None) -> list[GoalPose]:
    """`selection.count` goals from these clips (e.g. ``library.clips`` or ``library.split("test")``).

    Raises ValueError when fewer frames qualify than are asked for, saying how many did.
    """
    sel = selection or GoalSelection()
    owner, frames, poses = [], [], []
    for i, c in enumerate(clips):
        found = stable_frames(c.clip, sel)
        owner.append(np.full(found.size, i))
        frames.append(found)
        poses.append(c.clip.joint_pos[found])
    clip_of, frame_of = np.concatenate(owner or [[]]).astype(int), np.concatenate(frames or [[]]).astype(int)
    if clip_of.size < sel.count:
        raise ValueError(f"only {clip_of.size} frames of {len(clips)} clips are still enough for a goal; asked "
                         f"for {sel.count}. Loosen the GoalSelection thresholds or ask for fewer goals.")
    picked = farthest_points(np.concatenate(poses), sel.count, groups=clip_of, max_per_group=sel.max_per_clip)
    if len(picked) < sel.count:
        raise ValueError(f"{len(clips)} clips with at most {sel.max_per_clip} goals each give only "
                         f"{len(picked)} of the {sel.count} goals asked for; raise max_per_clip or ask for fewer.")
    return [goal_at(clips[clip_of[k]], int(frame_of[k]), sel.hold_s) for k in picked]


def farthest_points(points: np.ndarray, count: int, *, groups: np.ndarray | None = None,
                    max_per_group: int | None = None) -> list[int]:
    """Greedy farthest-point order of up to `count` row indices of `points` (N, n), deterministic.

    The first is the point farthest from the mean; each next one maximises the distance to its nearest chosen
    point among the points whose group has fewer than `max_per_group` chosen. Fewer than `count` come back
    only when the group cap runs out of eligible points.
    """
    group = np.zeros(len(points), dtype=int) if groups is None else np.asarray(groups)
    taken = np.zeros(group.max() + 1 if len(points) else 0, dtype=int)
    eligible = np.ones(len(points), dtype=bool)
    nearest = np.linalg.norm(points - points.mean(0), axis=-1)  # seeds the first pick only
    picked: list[int] = []
    while len(picked) < count and eligible.any():
        k = int(np.argmax(np.where(eligible, nearest, -np.inf)))
        picked.append(k)
        eligible[k] = False
        taken[group[k]] += 1
        if max_per_group is not None and taken[group[k]] >= max_per_group:
            eligible &= group != group[k]
        distance = np.linalg.norm(points - points[k], axis=-1)
        nearest = distance if len(picked) == 1 else np.minimum(nearest, distance)
    return picked


def goal_at(source: LibraryClip, frame: int, hold_s: float = GoalSelection().hold_s) -> GoalPose:
    """The goal pose of one frame (chosen by rule or by hand, e.g. `ufo prompt --goal CLIP:FRAME`)."""
    clip = source.clip
    joint, root, angular = (float(s[frame]) for s in hold_speeds(clip, hold_s))
    return GoalPose(clip=clip.name, dataset=source.dataset, split=source.split, frame=frame, fps=float(clip.fps),
                    joint_pos=[float(v) for v in clip.joint_pos[frame]], root_height=float(clip.root_pos[frame, 2]),
                    root_quat=[float(v) for v in clip.root_quat[frame]], joint_speed=joint, root_speed=root,
                    root_angular_speed=angular)


def goal_joint_positions(goals: Sequence[GoalPose]) -> np.ndarray:
    """(N, n) joint positions of the goals, for `ufo_core.eval.metrics.goal_reaching`."""
    return np.array([g.joint_pos for g in goals], dtype=np.float64)


# ---------------------------------------------------------------------------------------------- files


def save_goals(path: str | Path, goals: Sequence[GoalPose], selection: GoalSelection | None = None) -> Path:
    """Write goals (and the parameters that picked them) as JSON, atomically; floats round-trip exactly."""
    path = Path(path)
    data = GoalFile(format=GOALS_FORMAT, format_version=GOALS_FORMAT_VERSION, ufo_version=__version__,
                    selection=selection, goals=list(goals))
    atomic_write_text(path, json.dumps(data.model_dump(mode="json"), indent=1) + "\n")
    return path


def load_goals(path: str | Path) -> list[GoalPose]:
    """Read a goal file; a malformed one raises ConfigError naming the file and the field (e.g. goals.3.frame)."""
    path = Path(path)
    try:
        data: Any = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read goal file: {exc.strerror}", source=path) from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"not valid JSON: {exc}", source=path) from None
    if not isinstance(data, dict):
        raise ConfigError("a goal file is a JSON object with a 'goals' list", source=path)
    if data.get("format") != GOALS_FORMAT:
        raise FormatVersionError(f"{path}: expected a ufo '{GOALS_FORMAT}' file, found format={data.get('format')!r}")
    if data.get("format_version") != GOALS_FORMAT_VERSION:
        raise FormatVersionError(f"{path}: '{GOALS_FORMAT}' format version {data.get('format_version')!r} (written "
                                 f"by ufo {data.get('ufo_version', 'unknown')}); this ufo reads version "
                                 f"{GOALS_FORMAT_VERSION}")
    goals = GoalFile.from_data(data, source=path).goals
    width = len(goals[0].joint_pos)
    for i, g in enumerate(goals):
        if len(g.joint_pos) != width:
            raise ConfigError(f"{len(g.joint_pos)} joint positions where goal 0 has {width}",
                              field=f"goals.{i}.joint_pos", source=path)
    return goals
