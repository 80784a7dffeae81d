"""Tracking and goal-reaching metrics on recorded rollouts.

A rollout records W worlds in parallel for T steps: simulated joint positions ``q`` (W, T, n) and root positions
(W, T, 3), and for tracking the reference ``q_ref`` and reference root positions of the same shapes. World w's
clip covers steps ``t < lengths[w]``; everything after is padding and never enters a number. Step t of the
simulation is compared with step t of the reference: whether step 0 is the reset frame (error 0 by
construction, which the reference's in-training EMD includes and its joint-MAE tool leaves out) is the
caller's choice of what to record.

Tracking, per clip:
  * ``mae`` = mean over steps of e_t = mean_j |q_j(t) − q^ref_j(t)| (radians): the reference's
    ``joint_pos_mae_abs_mean_over_dof``, the headline "tracking MAE" of the paper (0.1266). ``mae_std`` is the
    std over the clip's steps of e_t, so `aggregate_tracking` can pool all steps of all clips exactly as that tool
    does (one mean and std over every step), besides the mean over clips.
  * ``mae_l2`` = mean over steps of ||q(t) − q^ref(t)||₂: the joint-vector norm of the issue's definition (and
    the reference's ``mpjpe_l`` without its ×1000 milli-radian scale).
  * ``emd`` = the Earth Mover's Distance between the unordered point clouds {q(t)} and {q^ref(t)} in R^n, uniform
    weights, Euclidean ground cost, solved exactly with POT's network simplex. **EMD ignores time**: it compares
    the sets of poses visited, so a rollout that plays the clip backwards, or in any shuffled order, scores 0.
    It is the reference's prioritisation signal and is reported for comparison; MAE is the metric that sees
    order. Cost: a T × T distance matrix per clip (T = 500 is 2 MB; a 10 000-frame clip would be 800 MB).
    A solve that stops before optimality raises `EmdNotConverged` rather than returning a wrong number.
  * falls: a world has fallen at step t when (a) its root is lower than ``min_height_fraction`` × the robot's
    standing height while the reference root at t is not (so tracking a lying-down or get-up frame is no fall),
    or (b) its root is farther than ``max_root_distance`` from the reference root, measured in 3-D: a drift
    across the floor and a collapse below a standing reference both count. The ``pre_fall_*`` metrics cover the
    steps before the first fall (all steps if none; None if it fell at step 0).
  * posture, beside the joint errors (a robot lying on the floor in its default pose has a small joint error):
    ``time_to_fall_s`` = (first fall step + 1) · dt, the control steps up to and including the fall when step 0
    is the state after the first action (as the suites record); an episode that never falls counts its whole
    length, so the mean over episodes is a lower bound when some survive. ``upright_share`` = share of the steps
    whose root is at least ``min_height_fraction`` × the standing height (the fall criterion's height line;
    ``reference_upright_share`` the same for the reference), ``root_height_err`` = mean over steps of
    |z − z^ref| (m), ``root_rot_err`` = mean over steps of the geodesic angle 2·acos|⟨u, u^ref⟩| between the root
    orientation quaternions (rad, heading included).

Goal reaching, per world with a fixed goal pose q_g: e_t = mean_j |q_j(t) − q_g,j|; ``final_mae`` = e at the
last step (the reference's ``final_joint_mae``), ``errors`` the whole curve. A goal is **reached** when at the
last step e_T < threshold *and* the robot's posture matches the goal's: upright (root at or above the height
line) for a goal whose own root is above it, down for a goal that lies; ``time_to_reach`` is the first step from
which both hold without a break to the end (None if not reached). So a robot lying in the default pose does not
reach a standing goal however close its joints are, nor does one that passes the pose on its way to the floor.
``reached_joints_only`` / ``time_to_reach_joints_only`` keep the reference's test: e_t < threshold at any step,
posture ignored (the first such step). A goal world
has fallen at the first step its root is below the line while the goal's is not; ``final_root_height_err`` is
|z_T − z_goal| and ``final_root_tilt_err`` the angle between the root's up axis and the goal's (heading is free).

Results are frozen dataclasses whose `to_dict` is plain JSON (floats, ints, bools, None: never NaN).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import warnings
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import numpy as np
import ot
import torch
from pydantic import Field
from scipy.spatial.distance import cdist

from ufo_core.config import StrictModel

ArrayLike = np.ndarray | torch.Tensor | Sequence[Any]

#: Network-simplex iteration cap: 100× the reference's 100 000, headroom for clips longer than its 10 s
#: (iterations grow faster than the point count). A non-optimal solve is an error either way (`EmdNotConverged`).
EMD_MAX_ITERATIONS = 10_000_000


class EmdNotConverged(RuntimeError):
    """POT's network simplex stopped before optimality: its value is an upper bound, not the EMD."""


class FallCriteria(StrictModel):
    """When a world counts as fallen (see the module docstring); distances in metres."""

    min_height_fraction: float = Field(default=0.5, gt=0, allow_inf_nan=False)
    max_root_distance: float = Field(default=0.5, gt=0, allow_inf_nan=False)


@dataclass(frozen=True)
class TrackingResult:
    """Metrics of one world tracking one clip. ``steps`` counts the valid (unpadded) steps."""

    clip: str
    dataset: str
    split: str
    steps: int
    mae: float
    mae_std: float
    mae_l2: float
    emd: float
    fell: bool
    first_fall_step: int | None
    pre_fall_steps: int
    pre_fall_mae: float | None
    pre_fall_mae_l2: float | None
    pre_fall_emd: float | None
    time_to_fall_s: float | None  # None when no dt was given
    upright_share: float
    reference_upright_share: float
    root_height_err: float
    root_rot_err: float | None  # None without root quaternions

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class GoalResult:
    """Goal reaching of one world: ``errors[t]`` is the mean absolute joint error at step t."""

    goal: str
    steps: int
    final_mae: float
    min_mae: float
    reached: bool  # at the last step: joint error below the threshold with the goal's posture (upright, or down)
    time_to_reach: int | None  # first step of the unbroken reached stretch that ends the episode
    reached_joints_only: bool  # joint error below the threshold at any step, posture ignored (the reference's)
    time_to_reach_joints_only: int | None
    goal_upright: bool
    fell: bool
    first_fall_step: int | None
    time_to_fall_s: float
    upright_share: float
    final_upright: bool
    final_root_height_err: float
    final_root_tilt_err: float | None  # None without root quaternions
    errors: list[float]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class PostureResult:
    """Falls and posture of one world with no reference (reward episodes): fallen when the root is below the
    height line (for rewards that ask the robot to lie down, that is the task)."""

    label: str
    steps: int
    fell: bool
    first_fall_step: int | None
    time_to_fall_s: float
    upright_share: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------------------------------- inputs


def as_numpy(x: ArrayLike) -> np.ndarray:
    """float64 numpy array from a numpy array, a torch tensor (any device, detached) or a nested sequence."""
    if isinstance(x, torch.Tensor):
        x = x.detach().to("cpu", torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def valid_lengths(lengths: ArrayLike | None, worlds: int, steps: int) -> np.ndarray:
    """Per-world valid step counts as ints in [1, steps]; None means every world uses all `steps`."""
    if lengths is None:
        return np.full(worlds, steps, dtype=np.int64)
    raw = lengths.detach().cpu().numpy() if isinstance(lengths, torch.Tensor) else np.asarray(lengths)
    if raw.shape != (worlds,) or not np.issubdtype(raw.dtype, np.integer):
        raise ValueError(f"lengths must be {worlds} integers, got dtype {raw.dtype} shape {raw.shape}")
    out = raw.astype(np.int64)
    if out.min() < 1 or out.max() > steps:
        raise ValueError(f"lengths must lie in [1, {steps}], got {out.min()}..{out.max()}")
    return out


def _mask(lengths: np.ndarray, steps: int) -> np.ndarray:
    return np.arange(steps)[None, :] < lengths[:, None]


def _check_finite(name: str, x: np.ndarray, mask: np.ndarray) -> None:
    bad = ~np.isfinite(x).reshape(*x.shape[:2], -1).all(-1) & mask
    if bad.any():
        w, t = np.argwhere(bad)[0]
        raise ValueError(f"{name} is not finite in world {w} at step {t} (a diverged simulation?)")


def _paired(name: str, a: ArrayLike, b: ArrayLike, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    x, y = as_numpy(a), as_numpy(b)
    if x.ndim != 3 or x.shape != y.shape or (width is not None and x.shape[2] != width):
        want = f"(W, T, {width})" if width is not None else "(W, T, n)"
        raise ValueError(f"{name} and its reference must both be {want}, got {x.shape} and {y.shape}")
    return x, y


# ---------------------------------------------------------------------------------------------- per step


def joint_abs_error(q: ArrayLike, q_ref: ArrayLike) -> np.ndarray:
    """(W, T) mean over joints of |q − q_ref|; `q_ref` may be (W, n) for one pose per world."""
    x, y = as_numpy(q), as_numpy(q_ref)
    return np.abs(x - (y[:, None] if y.ndim == 2 else y)).mean(-1)


def joint_l2_error(q: ArrayLike, q_ref: ArrayLike) -> np.ndarray:
    """(W, T) Euclidean norm of q − q_ref over joints."""
    return np.linalg.norm(as_numpy(q) - as_numpy(q_ref), axis=-1)


def emd(x: ArrayLike, y: ArrayLike, *, max_iterations: int = EMD_MAX_ITERATIONS) -> float:
    """Exact EMD between point clouds x (N, n) and y (M, n) with uniform weights and Euclidean cost.

    Order is ignored (see the module docstring). Raises `EmdNotConverged` unless POT reports an optimal solve.
    """
    a, b = as_numpy(x), as_numpy(y)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise ValueError(f"EMD needs two non-empty (N, n) clouds of one dimension, got {a.shape} and {b.shape}")
    cost = cdist(a, b)  # from differences: exact zeros for equal poses, unlike POT's |a|² + |b|² − 2ab form
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # POT warns on a non-optimal solve; we raise instead
        value, log = ot.emd2(np.full(len(a), 1.0 / len(a)), np.full(len(b), 1.0 / len(b)), cost,
                             numItermax=max_iterations, log=True)
    if log["result_code"] != 1:
        raise EmdNotConverged(f"EMD of {len(a)} × {len(b)} points not optimal: {log['warning']} "
                              f"(max_iterations={max_iterations})")
    return max(float(value), 0.0)


#: a process pool starts in seconds (each worker imports numpy, POT and this module): only worth it for many
#: solves on many cores, e.g. a whole motion set on a GPU host; a 2-core machine always solves in process
PARALLEL_EMD_MIN = 256
PARALLEL_EMD_MIN_CORES = 4


def emd_many(pairs: Sequence[tuple[np.ndarray, np.ndarray]], *, max_iterations: int = EMD_MAX_ITERATIONS,
             workers: int | None = None) -> list[float]:
    """`emd` of every (x, y) pair, in order. Many solves (a whole motion set: ~60 ms each at 500 points) run
    in a pool of processes, one per available core: POT's solver holds the GIL, so threads would not help."""
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = min(workers or available, len(pairs))
    if workers < PARALLEL_EMD_MIN_CORES or len(pairs) < PARALLEL_EMD_MIN:
        return [emd(x, y, max_iterations=max_iterations) for x, y in pairs]
    # spawn, not fork: the caller may hold CUDA or simulator threads that a forked child must not inherit
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(partial(_emd_pair, max_iterations=max_iterations), pairs,
                             chunksize=max(1, len(pairs) // (4 * workers))))


def _emd_pair(pair: tuple[np.ndarray, np.ndarray], *, max_iterations: int) -> float:
    return emd(pair[0], pair[1], max_iterations=max_iterations)


# ---------------------------------------------------------------------------------------------- falls


def first_fall_steps(root: ArrayLike, root_ref: ArrayLike, *, standing_height: float,
                     lengths: ArrayLike | None = None,
                     criteria: FallCriteria | None = None) -> list[int | None]:
    """First valid step at which each world has fallen (module docstring), or None."""
    if not standing_height > 0:
        raise ValueError(f"standing_height must be positive, got {standing_height}")
    crit = criteria or FallCriteria()
    pos, ref = _paired("root", root, root_ref, width=3)
    mask = _mask(valid_lengths(lengths, pos.shape[0], pos.shape[1]), pos.shape[1])
    _check_finite("root", pos, mask)
    _check_finite("reference root", ref, mask)
    low = crit.min_height_fraction * standing_height
    too_low = (pos[..., 2] < low) & (ref[..., 2] >= low)
    too_far = np.linalg.norm(pos - ref, axis=-1) > crit.max_root_distance
    fallen = (too_low | too_far) & mask
    return [int(np.argmax(f)) if f.any() else None for f in fallen]


def upright(root: ArrayLike, *, standing_height: float, criteria: FallCriteria | None = None) -> np.ndarray:
    """Whether each root position (…, 3) is at or above the fall criterion's height line (…)."""
    if not standing_height > 0:
        raise ValueError(f"standing_height must be positive, got {standing_height}")
    return as_numpy(root)[..., 2] >= (criteria or FallCriteria()).min_height_fraction * standing_height


def time_to_fall(first_fall_step: int | None, steps: int, dt: float) -> float:
    """(first_fall_step + 1) · dt, or steps · dt for an episode that never fell (censored at its length)."""
    return (steps if first_fall_step is None else first_fall_step + 1) * dt


def _unit_quat(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def quat_angle(q: ArrayLike, q_ref: ArrayLike) -> np.ndarray:
    """Geodesic angle (rad, in [0, π]) between orientations given as quaternions (…, 4), either sign."""
    a, b = _unit_quat(as_numpy(q)), _unit_quat(as_numpy(q_ref))
    return 2 * np.arccos(np.clip(np.abs((a * b).sum(-1)), 0.0, 1.0))


def up_axis(q: ArrayLike) -> np.ndarray:
    """The body z axis in the world (…, 3) of quaternions (w, x, y, z) (…, 4)."""
    w, x, y, z = np.moveaxis(_unit_quat(as_numpy(q)), -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def tilt_error(q: ArrayLike, q_ref: ArrayLike) -> np.ndarray:
    """Angle (rad) between the up axes of two orientations: their difference in tilt, heading ignored."""
    return np.arccos(np.clip((up_axis(q) * up_axis(q_ref)).sum(-1), -1.0, 1.0))


def posture_metrics(root: ArrayLike, *, standing_height: float, dt: float, lengths: ArrayLike | None = None,
                    criteria: FallCriteria | None = None,
                    labels: Sequence[str] | None = None) -> list[PostureResult]:
    """Falls and upright share of worlds with no reference (root (W, T, 3)): fallen at the first step whose
    root is below the height line."""
    pos = as_numpy(root)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f"root must be (W, T, 3), got {pos.shape}")
    worlds, steps = pos.shape[:2]
    n = valid_lengths(lengths, worlds, steps)
    _check_finite("root", pos, _mask(n, steps))
    up = upright(pos, standing_height=standing_height, criteria=criteria)
    names = _labels("labels", labels, worlds)
    out = []
    for w in range(worlds):
        k = int(n[w])
        down = np.flatnonzero(~up[w, :k])
        first = int(down[0]) if down.size else None
        out.append(PostureResult(label=names[w], steps=k, fell=first is not None, first_fall_step=first,
                                 time_to_fall_s=time_to_fall(first, k, dt), upright_share=float(up[w, :k].mean())))
    return out


# ---------------------------------------------------------------------------------------------- tracking


def tracking_metrics(q: ArrayLike, q_ref: ArrayLike, root: ArrayLike, root_ref: ArrayLike, *,
                     standing_height: float, lengths: ArrayLike | None = None,
                     criteria: FallCriteria | None = None, clips: Sequence[str] | None = None,
                     datasets: Sequence[str] | None = None, splits: Sequence[str] | None = None,
                     root_quat: ArrayLike | None = None, root_quat_ref: ArrayLike | None = None,
                     dt: float | None = None, emd_max_iterations: int = EMD_MAX_ITERATIONS) -> list[TrackingResult]:
    """One `TrackingResult` per world; `clips`, `datasets`, `splits` label them for `aggregate_tracking`.
    `root_quat`, `root_quat_ref` (W, T, 4; w, x, y, z) give the root orientation error, `dt` (seconds per step)
    the time to fall."""
    x, y = _paired("q", q, q_ref)
    worlds, steps = x.shape[:2]
    n = valid_lengths(lengths, worlds, steps)
    mask = _mask(n, steps)
    _check_finite("q", x, mask)
    _check_finite("reference q", y, mask)
    falls = first_fall_steps(root, root_ref, standing_height=standing_height, lengths=n, criteria=criteria)
    abs_err, l2_err = joint_abs_error(x, y), joint_l2_error(x, y)
    pos, ref = as_numpy(root), as_numpy(root_ref)
    up, ref_up = (upright(p, standing_height=standing_height, criteria=criteria) for p in (pos, ref))
    height_err = np.abs(pos[..., 2] - ref[..., 2])
    rot_err = None
    if (root_quat is None) != (root_quat_ref is None):
        raise ValueError("give both root_quat and root_quat_ref, or neither")
    if root_quat is not None:
        quats = _paired("root_quat", root_quat, root_quat_ref, width=4)
        if quats[0].shape[:2] != (worlds, steps):
            raise ValueError(f"root_quat must be ({worlds}, {steps}, 4), got {quats[0].shape}")
        for name, value in zip(("root_quat", "reference root_quat"), quats, strict=True):
            _check_finite(name, value, mask)
        rot_err = quat_angle(*quats)
    labels = [_labels(name, values, worlds) for name, values in (("clips", clips), ("datasets", datasets),
                                                                  ("splits", splits))]
    cuts = [int(n[w]) if falls[w] is None else falls[w] for w in range(worlds)]
    pre_fall = [w for w in range(worlds) if 0 < cuts[w] < n[w]]
    values = emd_many([(x[w, :n[w]], y[w, :n[w]]) for w in range(worlds)]
                      + [(x[w, :cuts[w]], y[w, :cuts[w]]) for w in pre_fall], max_iterations=emd_max_iterations)
    pre_emds = dict(zip(pre_fall, values[worlds:], strict=True))
    results = []
    for w in range(worlds):
        k, cut, full_emd = int(n[w]), cuts[w], values[w]
        pre_emd = full_emd if cut == k else pre_emds.get(w)
        results.append(TrackingResult(
            clip=labels[0][w], dataset=labels[1][w], split=labels[2][w], steps=k,
            mae=float(abs_err[w, :k].mean()), mae_std=float(abs_err[w, :k].std()),
            mae_l2=float(l2_err[w, :k].mean()), emd=full_emd, fell=falls[w] is not None,
            first_fall_step=falls[w], pre_fall_steps=cut,
            pre_fall_mae=float(abs_err[w, :cut].mean()) if cut else None,
            pre_fall_mae_l2=float(l2_err[w, :cut].mean()) if cut else None, pre_fall_emd=pre_emd,
            time_to_fall_s=None if dt is None else time_to_fall(falls[w], k, dt),
            upright_share=float(up[w, :k].mean()), reference_upright_share=float(ref_up[w, :k].mean()),
            root_height_err=float(height_err[w, :k].mean()),
            root_rot_err=None if rot_err is None else float(rot_err[w, :k].mean())))
    return results


def _labels(name: str, values: Sequence[str] | None, worlds: int) -> list[str]:
    if values is None:
        return [""] * worlds
    if len(values) != worlds:
        raise ValueError(f"{name} has {len(values)} labels for {worlds} worlds")
    return [str(v) for v in values]


# ---------------------------------------------------------------------------------------------- goals


def goal_reaching(q: ArrayLike, goals: ArrayLike, *, root: ArrayLike, goal_root_height: ArrayLike,
                  standing_height: float, dt: float, threshold: float = 0.1, lengths: ArrayLike | None = None,
                  labels: Sequence[str] | None = None, criteria: FallCriteria | None = None,
                  root_quat: ArrayLike | None = None, goal_root_quat: ArrayLike | None = None) -> list[GoalResult]:
    """One `GoalResult` per world for joint positions q (W, T, n) and root positions `root` (W, T, 3) held
    against goal poses (W, n) whose roots are at `goal_root_height` (W,); `root_quat` (W, T, 4) and
    `goal_root_quat` (W, 4) give the final tilt error.

    Reached means e_T < `threshold` (radians, mean over joints) with the goal's posture (module docstring) at
    the world's last valid step T; `time_to_reach` is the step from which that holds to the end. `final_mae` is
    e at the last valid step.
    """
    x, g = as_numpy(q), as_numpy(goals)
    if x.ndim != 3 or g.shape != (x.shape[0], x.shape[2]):
        raise ValueError(f"q must be (W, T, n) and goals (W, n), got {x.shape} and {g.shape}")
    if not threshold > 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    worlds, steps = x.shape[:2]
    pos, goal_z = as_numpy(root), as_numpy(goal_root_height)
    if pos.shape != (worlds, steps, 3) or goal_z.shape != (worlds,):
        raise ValueError(f"root must be ({worlds}, {steps}, 3) and goal_root_height ({worlds},), got {pos.shape} "
                         f"and {goal_z.shape}")
    n = valid_lengths(lengths, worlds, steps)
    mask = _mask(n, steps)
    _check_finite("q", x, mask)
    _check_finite("root", pos, mask)
    if not np.isfinite(g).all() or not np.isfinite(goal_z).all():
        raise ValueError("goal poses are not finite")
    tilt = None
    if (root_quat is None) != (goal_root_quat is None):
        raise ValueError("give both root_quat and goal_root_quat, or neither")
    if root_quat is not None:
        rq, gq = as_numpy(root_quat), as_numpy(goal_root_quat)
        if rq.shape != (worlds, steps, 4) or gq.shape != (worlds, 4):
            raise ValueError(f"root_quat must be ({worlds}, {steps}, 4) and goal_root_quat ({worlds}, 4), got "
                             f"{rq.shape} and {gq.shape}")
        tilt = tilt_error(rq, gq[:, None])
    err = joint_abs_error(x, g)
    up = upright(pos, standing_height=standing_height, criteria=criteria)
    goal_up = goal_z >= (criteria or FallCriteria()).min_height_fraction * standing_height
    names = _labels("labels", labels, worlds)
    results = []
    for w in range(worlds):
        k = int(n[w])
        curve, posture_ok = err[w, :k], up[w, :k] == goal_up[w]
        close = curve < threshold
        joints_only, missed = np.flatnonzero(close), np.flatnonzero(~(close & posture_ok))
        held = bool(not missed.size or missed[-1] < k - 1)
        since = (int(missed[-1]) + 1 if missed.size else 0) if held else None
        down = np.flatnonzero(~up[w, :k]) if goal_up[w] else np.empty(0, dtype=np.int64)
        first_fall = int(down[0]) if down.size else None
        results.append(GoalResult(
            goal=names[w], steps=k, final_mae=float(curve[-1]), min_mae=float(curve.min()),
            reached=held, time_to_reach=since,
            reached_joints_only=bool(joints_only.size),
            time_to_reach_joints_only=int(joints_only[0]) if joints_only.size else None,
            goal_upright=bool(goal_up[w]), fell=first_fall is not None, first_fall_step=first_fall,
            time_to_fall_s=time_to_fall(first_fall, k, dt), upright_share=float(up[w, :k].mean()),
            final_upright=bool(up[w, k - 1]), final_root_height_err=float(abs(pos[w, k - 1, 2] - goal_z[w])),
            final_root_tilt_err=None if tilt is None else float(tilt[w, k - 1]),
            errors=[float(e) for e in curve]))
    return results


# ---------------------------------------------------------------------------------------------- aggregates


def summarize(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """count, mean, std (population, ddof 0), min and max of the values that are not None."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if not v.size:
        return {"count": 0, "mean": None, "std": None, "min": None, "max": None}
    return {"count": int(v.size), "mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "max": float(v.max())}


def distribution(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """`summarize` plus the quartiles q25, median, q75 (numpy's linear interpolation)."""
    kept = [float(x) for x in values if x is not None]
    q = np.quantile(kept, [0.25, 0.5, 0.75]) if kept else [None] * 3
    return summarize(kept) | {"q25": _float(q[0]), "median": _float(q[1]), "q75": _float(q[2])}


def _float(x) -> float | None:
    return None if x is None else float(x)


def aggregate_posture(results: Sequence[PostureResult]) -> dict[str, Any]:
    """Episodes, falls, fall rate, time to fall (with its quartiles) and upright share over posture results."""
    falls = sum(r.fell for r in results)
    return {"episodes": len(results), "falls": falls, "fall_rate": falls / len(results) if results else None,
            "time_to_fall_s": distribution(r.time_to_fall_s for r in results),
            "upright_share": summarize(r.upright_share for r in results)}


def aggregate_tracking(results: Sequence[TrackingResult]) -> dict[str, Any]:
    """Means over clips, fall count, the MAE pooled over all steps, and the same per dataset and per split.

    ``mae_over_steps`` weights clips by their step counts: the reference tool's global mean and std over every
    step of every clip, the number to set against the paper's 0.1266. Groups appear only when labelled.
    """
    out = _tracking_summary(results)
    for key, attr in (("by_dataset", "dataset"), ("by_split", "split")):
        groups = _group(results, attr)
        if groups:
            out[key] = {name: _tracking_summary(members) for name, members in groups.items()}
    return out


def aggregate_goals(results: Sequence[GoalResult]) -> dict[str, Any]:
    """Goal count, how many were reached (with the goal's posture; and joints only), final MAE statistics,
    time-to-reach over the reached ones, falls, time to fall, upright share and final root errors."""
    falls = sum(r.fell for r in results)
    return {"goals": len(results), "reached": sum(r.reached for r in results),
            "reached_joints_only": sum(r.reached_joints_only for r in results),
            "final_mae": summarize(r.final_mae for r in results),
            "time_to_reach": summarize(r.time_to_reach for r in results),
            "time_to_reach_joints_only": summarize(r.time_to_reach_joints_only for r in results),
            "falls": falls, "fall_rate": falls / len(results) if results else None,
            "time_to_fall_s": distribution(r.time_to_fall_s for r in results),
            "upright_share": summarize(r.upright_share for r in results),
            "final_upright": sum(r.final_upright for r in results),
            "final_root_height_err": summarize(r.final_root_height_err for r in results),
            "final_root_tilt_err": summarize(r.final_root_tilt_err for r in results)}


def _tracking_summary(results: Sequence[TrackingResult]) -> dict[str, Any]:
    falls = sum(r.fell for r in results)
    out: dict[str, Any] = {"clips": len(results), "falls": falls,
                           "fall_rate": falls / len(results) if results else None,
                           "mae_over_steps": _pooled(results),
                           "time_to_fall_s": distribution(r.time_to_fall_s for r in results)}
    for name in ("mae", "mae_l2", "emd", "pre_fall_mae", "pre_fall_mae_l2", "pre_fall_emd", "upright_share",
                 "reference_upright_share", "root_height_err", "root_rot_err"):
        out[name] = summarize(getattr(r, name) for r in results)
    return out


def _pooled(results: Sequence[TrackingResult]) -> dict[str, float | int | None]:
    """Mean and std of e_t over the union of all clips' steps, from each clip's count, mean and std."""
    steps = sum(r.steps for r in results)
    if not steps:
        return {"steps": 0, "mean": None, "std": None}
    mean = sum(r.steps * r.mae for r in results) / steps
    second = sum(r.steps * (r.mae_std**2 + r.mae**2) for r in results) / steps
    return {"steps": steps, "mean": mean, "std": math.sqrt(max(second - mean**2, 0.0))}


def _group(results: Sequence[TrackingResult], attr: str) -> dict[str, list[TrackingResult]]:
    """Results by the value of a label attribute; unlabelled ("") results belong to no group."""
    groups: dict[str, list[TrackingResult]] = {}
    for r in results:
        if label := getattr(r, attr):
            groups.setdefault(label, []).append(r)
    return groups
