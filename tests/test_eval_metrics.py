"""Tracking and goal-reaching metrics against independent truth: exact replays, hand-computed offsets, a
brute-force EMD over all permutations, crafted falls and an exponential approach to a goal, time to fall and
upright share from known root-height traces, orientation errors of known rotations, and goal success that a
real G1 lying on the floor in its default pose (MuJoCo) does not get."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import torch

from ufo_core.eval.metrics import (
    EmdNotConverged,
    FallCriteria,
    aggregate_goals,
    aggregate_tracking,
    emd,
    first_fall_steps,
    goal_reaching,
    joint_abs_error,
    posture_metrics,
    quat_angle,
    tilt_error,
    tracking_metrics,
)

STANDING = 0.8  # standing root height of a made-up robot, metres
N = 29
DT = 0.02


def reference(worlds: int = 3, steps: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random joint trajectories and standing root positions walking forward."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps)[None, :, None] * 0.02
    q = 0.5 * np.sin(2 * np.pi * rng.uniform(0.3, 1.5, (worlds, 1, N)) * t + rng.uniform(0, 6, (worlds, 1, N)))
    root = np.zeros((worlds, steps, 3))
    root[..., 0] = 0.5 * t[..., 0]
    root[..., 2] = STANDING
    return q, root


def track(q, q_ref, root, root_ref, **kw):
    return tracking_metrics(q, q_ref, root, root_ref, standing_height=STANDING, dt=DT, **kw)


def reach(q, goals, *, root=None, goal_height=None, **kw):
    """goal_reaching with standing roots (and standing goals) unless given."""
    worlds, steps = np.shape(q)[:2]
    root = np.full((worlds, steps, 3), STANDING) if root is None else root
    goal_height = np.full(worlds, STANDING) if goal_height is None else goal_height
    return goal_reaching(q, goals, root=root, goal_root_height=goal_height, standing_height=STANDING, dt=DT, **kw)


# ---------------------------------------------------------------------------------------------- tracking


def test_exact_replay_scores_zero():
    q, root = reference()
    for r in track(q, q, root, root):
        assert (r.mae, r.mae_std, r.mae_l2) == (0.0, 0.0, 0.0)
        assert r.emd == pytest.approx(0.0, abs=1e-12)
        assert not r.fell and r.first_fall_step is None and r.pre_fall_steps == r.steps == 40
        assert r.pre_fall_mae == 0.0 and r.pre_fall_emd == r.emd


def test_constant_offset():
    q, root = reference()
    c = -0.07
    offset = np.full(N, c)
    (r, *_) = track(q + offset, q, root, root)
    assert r.mae == pytest.approx(abs(c), rel=1e-12)
    assert r.mae_std == pytest.approx(0.0, abs=1e-12)
    assert r.mae_l2 == pytest.approx(abs(c) * math.sqrt(N), rel=1e-12)
    # a translated cloud of equal size and uniform weights: the identity matching is optimal, cost |offset|
    assert r.emd == pytest.approx(abs(c) * math.sqrt(N), rel=1e-9)
    # a per-joint offset vector: MAE is the mean of |c_j|, EMD its norm
    vec = np.random.default_rng(1).normal(0, 0.1, N)
    (r, *_) = track(q + vec, q, root, root)
    assert r.mae == pytest.approx(np.abs(vec).mean(), rel=1e-12)
    assert r.emd == pytest.approx(np.linalg.norm(vec), rel=1e-9)


def test_emd_matches_brute_force_over_permutations():
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, y = rng.normal(size=(6, 4)), rng.normal(size=(6, 4))
        cost = np.linalg.norm(x[:, None] - y[None], axis=-1)
        best = min(cost[range(6), p].sum() for p in itertools.permutations(range(6))) / 6
        assert emd(x, y) == pytest.approx(best, rel=1e-10)
        assert emd(torch.as_tensor(x), torch.as_tensor(y)) == pytest.approx(best, rel=1e-10)


def test_emd_ignores_time_order():
    """Documented limitation: a rollout that plays the reference backwards has EMD 0 but a large MAE."""
    q, root = reference(worlds=1)
    (r, *_) = track(q[:, ::-1], q, root, root)
    assert r.emd == pytest.approx(0.0, abs=1e-12)
    assert r.mae > 0.1


def test_non_converged_emd_raises():
    rng = np.random.default_rng(3)
    with pytest.raises(EmdNotConverged, match="not optimal"):
        emd(rng.normal(size=(200, 29)), rng.normal(size=(200, 29)), max_iterations=10)


def test_padding_never_counts():
    q_ref, root_ref = reference(worlds=2, steps=50)
    rng = np.random.default_rng(4)
    q = q_ref + rng.normal(0, 0.05, q_ref.shape)
    root = root_ref + rng.normal(0, 0.01, root_ref.shape)
    lengths = np.array([50, 23])
    padded = [a.copy() for a in (q, q_ref, root, root_ref)]
    for a in padded:
        a[1, 23:] = rng.normal(0, 100.0, a[1, 23:].shape)  # garbage, including roots far away and underground
    padded[0][1, 30] = np.nan  # even non-finite padding is ignored
    long, short = track(*padded, lengths=torch.as_tensor(lengths))
    (alone,) = track(q[1:, :23], q_ref[1:, :23], root[1:, :23], root_ref[1:, :23])
    assert short == alone
    assert short.steps == 23 and not short.fell
    (first,) = track(q[:1], q_ref[:1], root[:1], root_ref[:1])
    assert long == first


def test_non_finite_valid_step_is_an_error():
    q, root = reference(worlds=2)
    q[1, 5, 3] = np.inf
    with pytest.raises(ValueError, match="world 1 at step 5"):
        track(q, q.copy(), root, root)


def test_falls_and_pre_fall_metrics():
    q_ref, root_ref = reference(worlds=4, steps=30)
    q = q_ref + 0.1
    q[:, 12:] += 1.0  # after step 12 the tracking is much worse
    root = root_ref.copy()
    root[0, 12:, 2] = 0.3  # world 0 drops below 0.5 * 0.8 = 0.4 m at step 12
    root[1, 17:, 1] = 0.51  # world 1 drifts 0.51 m sideways at step 17 (3-D distance > 0.5)
    root_ref[2, 5:, 2] = 0.2  # world 2 follows a reference that lies down: low but no fall
    root[2, 5:, 2] = 0.2
    root[3, :, 2] = 0.1  # world 3 is down from the start
    results = track(q, q_ref, root, root_ref)
    assert [r.first_fall_step for r in results] == [12, 17, None, 0]
    assert [r.fell for r in results] == [True, True, False, True]
    a, b, c, d = results
    assert a.pre_fall_steps == 12 and a.pre_fall_mae == pytest.approx(0.1, rel=1e-12)
    assert a.pre_fall_emd == pytest.approx(0.1 * math.sqrt(N), rel=1e-9)
    assert a.mae == pytest.approx((12 * 0.1 + 18 * 1.1) / 30, rel=1e-12)
    assert b.pre_fall_steps == 17 and b.pre_fall_mae_l2 == pytest.approx((12 * 0.1 + 5 * 1.1) / 17 * math.sqrt(N))
    assert c.pre_fall_steps == 30 and c.pre_fall_mae == c.mae
    assert d.pre_fall_steps == 0 and d.pre_fall_mae is None and d.pre_fall_emd is None
    # the thresholds are the criteria's: a stricter height fraction or distance moves the first fall
    stricter = FallCriteria(min_height_fraction=0.3, max_root_distance=0.6)
    assert first_fall_steps(root, root_ref, standing_height=STANDING, criteria=stricter) == [None, None, None, 0]


def test_results_and_aggregates_serialise_to_json():
    q_ref, root_ref = reference(worlds=4, steps=30)
    q = q_ref + np.array([0.1, 0.2, 0.3, 0.4])[:, None, None]
    root = root_ref.copy()
    root[3, 10:, 2] = 0.0
    lengths = [30, 20, 10, 30]
    results = track(q, q_ref, root, root_ref, lengths=lengths, clips=list("abcd"),
                    datasets=["x", "x", "y", "y"], splits=["train", "train", "train", "test"])
    rows = json.loads(json.dumps([r.to_dict() for r in results], allow_nan=False))
    assert rows[3]["first_fall_step"] == 10 and rows[0]["first_fall_step"] is None
    summary = aggregate_tracking(results)
    json.dumps(summary, allow_nan=False)
    assert summary["clips"] == 4 and summary["falls"] == 1 and summary["fall_rate"] == 0.25
    assert summary["mae"]["mean"] == pytest.approx(0.25)
    assert summary["mae"]["std"] == pytest.approx(np.std([0.1, 0.2, 0.3, 0.4]))
    # pooled over steps, as the reference's joint-MAE tool reports it: per-step errors of all clips together
    steps = np.concatenate([np.full(n, e) for n, e in zip(lengths, [0.1, 0.2, 0.3, 0.4], strict=True)])
    assert summary["mae_over_steps"]["steps"] == 90
    assert summary["mae_over_steps"]["mean"] == pytest.approx(steps.mean())
    assert summary["mae_over_steps"]["std"] == pytest.approx(steps.std())
    assert set(summary["by_dataset"]) == {"x", "y"} and summary["by_dataset"]["y"]["falls"] == 1
    assert summary["by_split"]["test"]["mae"]["mean"] == pytest.approx(0.4)
    assert summary["by_split"]["test"]["pre_fall_mae"]["count"] == 1
    assert "by_dataset" not in aggregate_tracking(track(q, q_ref, root, root_ref))


def test_bad_inputs():
    q, root = reference(worlds=2)
    with pytest.raises(ValueError, match="lengths must lie in"):
        track(q, q, root, root, lengths=[40, 0])
    with pytest.raises(ValueError, match="integers"):
        track(q, q, root, root, lengths=[40.0, 3.0])
    with pytest.raises(ValueError, match="reference"):
        track(q, q[:, :-1], root, root)
    with pytest.raises(ValueError, match="labels for 2 worlds"):
        track(q, q, root, root, clips=["a"])


# ---------------------------------------------------------------------------------------------- goals


def test_goal_reaching_on_an_exponential_approach():
    rng = np.random.default_rng(5)
    goals = rng.uniform(-1, 1, (3, N))
    start = goals + rng.choice([-1.0, 1.0], (3, N)) * 0.8  # every joint 0.8 rad away
    t = np.arange(100)[None, :, None]
    tau = np.array([10.0, 25.0, 1e9])[:, None, None]  # the last one never moves
    q = goals[:, None] + (start - goals)[:, None] * np.exp(-t / tau)
    results = reach(torch.as_tensor(q), goals, threshold=0.1, labels=["fast", "slow", "stuck"])
    fast, slow, stuck = results
    # e_t = 0.8 exp(-t / tau) < 0.1  <=>  t > tau ln 8
    assert fast.time_to_reach == math.floor(10 * math.log(8)) + 1 and fast.reached
    assert slow.time_to_reach == math.floor(25 * math.log(8)) + 1
    assert stuck.time_to_reach is None and not stuck.reached
    assert fast.final_mae == pytest.approx(0.8 * math.exp(-99 / 10), rel=1e-9)
    assert stuck.final_mae == pytest.approx(0.8, rel=1e-6) and stuck.min_mae == pytest.approx(0.8, rel=1e-6)
    np.testing.assert_allclose(slow.errors, 0.8 * np.exp(-np.arange(100) / 25), rtol=1e-9)
    np.testing.assert_allclose(joint_abs_error(q, goals)[1], slow.errors, rtol=0, atol=0)
    # shorter episodes: the final error is at the last valid step, the padding is ignored
    q[0, 20:] = 50.0
    short = reach(q, goals, lengths=np.array([20, 100, 100]))[0]
    assert short.steps == 20 and short.final_mae == pytest.approx(0.8 * math.exp(-19 / 10), rel=1e-9)
    assert short.time_to_reach is None  # 19 < 10 ln 8 ≈ 20.8: not reached within its 20 steps
    summary = aggregate_goals(results)
    json.dumps([r.to_dict() for r in results] + [summary], allow_nan=False)
    assert summary["goals"] == 3 and summary["reached"] == 2 and summary["time_to_reach"]["count"] == 2
    assert summary["final_mae"]["max"] == pytest.approx(0.8, rel=1e-6)


def test_goal_shapes_are_checked():
    with pytest.raises(ValueError, match="goals"):
        reach(np.zeros((2, 5, N)), np.zeros((3, N)))


def test_emd_many_in_a_process_pool_equals_one_by_one():
    """The pool path (forced here with 4 workers and a low threshold) gives the in-process numbers, in order."""
    from ufo_core.eval import metrics

    rng = np.random.default_rng(3)
    pairs = [(rng.normal(size=(20, 3)), rng.normal(size=(20, 3)) + 0.1 * i) for i in range(8)]
    old = metrics.PARALLEL_EMD_MIN
    metrics.PARALLEL_EMD_MIN = 1
    try:
        pooled = metrics.emd_many(pairs, workers=4)
    finally:
        metrics.PARALLEL_EMD_MIN = old
    assert pooled == [metrics.emd(x, y) for x, y in pairs]


# ---------------------------------------------------------------------------------------------- posture


def test_time_to_fall_upright_share_and_root_errors_from_known_root_traces():
    """World 0's root sinks linearly from 0.8 m to 0 over 50 steps (below the 0.4 m line from step 25 on),
    world 1 stands throughout, world 2 lies from the start; world 0 is also tilted 0.3 rad about x."""
    q_ref, root_ref = reference(worlds=3, steps=50)
    root = root_ref.copy()
    t = np.arange(50)
    root[0, :, 2] = 0.8 * (1 - t / 49)
    root[2, :, 2] = 0.1
    ident = np.tile([1.0, 0.0, 0.0, 0.0], (3, 50, 1))
    quat = ident.copy()
    quat[0] = [math.cos(0.15), math.sin(0.15), 0.0, 0.0]
    sinking, standing, lying = track(q_ref, q_ref, root, root_ref, root_quat=quat, root_quat_ref=ident)
    assert [r.first_fall_step for r in (sinking, standing, lying)] == [25, None, 0]
    assert sinking.time_to_fall_s == pytest.approx(26 * DT)  # 26 control steps, the 26th one down
    assert standing.time_to_fall_s == pytest.approx(50 * DT)  # never fell: its whole length (censored)
    assert lying.time_to_fall_s == pytest.approx(DT)
    assert (sinking.upright_share, standing.upright_share, lying.upright_share) == (0.5, 1.0, 0.0)
    assert sinking.reference_upright_share == 1.0
    assert sinking.root_height_err == pytest.approx(0.4, rel=1e-12)  # mean of 0.8 t / 49 over t = 0..49
    assert standing.root_height_err == 0.0 and lying.root_height_err == pytest.approx(0.7)
    assert sinking.root_rot_err == pytest.approx(0.3, rel=1e-9) and standing.root_rot_err == 0.0
    summary = aggregate_tracking([sinking, standing, lying])
    ttf = summary["time_to_fall_s"]
    assert summary["fall_rate"] == pytest.approx(2 / 3)
    assert ttf["mean"] == pytest.approx((0.52 + 1.0 + 0.02) / 3) and ttf["median"] == pytest.approx(0.52)
    assert ttf["q25"] == pytest.approx(0.27) and ttf["q75"] == pytest.approx(0.76)  # linear interpolation
    assert summary["upright_share"]["mean"] == pytest.approx(0.5)
    assert track(q_ref, q_ref, root, root_ref)[0].root_rot_err is None  # no quaternions, no orientation error
    assert tracking_metrics(q_ref, q_ref, root, root_ref, standing_height=STANDING)[0].time_to_fall_s is None


def test_orientation_errors_of_known_rotations():
    def about(axis: str, angle: float) -> np.ndarray:
        q = np.zeros(4)
        q[0], q["wxyz".index(axis)] = math.cos(angle / 2), math.sin(angle / 2)
        return q

    ident = about("z", 0.0)
    assert quat_angle(about("x", 0.3), ident) == pytest.approx(0.3)
    assert quat_angle(-about("y", 0.7), ident) == pytest.approx(0.7)  # q and −q are one orientation
    assert quat_angle(about("z", 0.5), ident) == pytest.approx(0.5)  # heading counts in the full angle ...
    assert tilt_error(about("z", 0.5), ident) == pytest.approx(0.0, abs=1e-7)  # ... not in the tilt
    assert tilt_error(about("x", math.pi / 2), ident) == pytest.approx(math.pi / 2)  # lying on its side


def test_falls_without_a_reference_are_the_root_below_the_line():
    root = np.full((2, 20, 3), STANDING)
    root[1, 7:, 2] = 0.2
    still, fallen = posture_metrics(root, standing_height=STANDING, dt=DT, labels=["a", "b"])
    assert (still.fell, still.time_to_fall_s, still.upright_share) == (False, pytest.approx(20 * DT), 1.0)
    assert (fallen.first_fall_step, fallen.time_to_fall_s, fallen.upright_share) == (7, pytest.approx(8 * DT), 0.35)


def test_goal_success_needs_the_goals_posture():
    """Joints exactly at the goal: reached when the robot's posture is the goal's (standing for a standing goal,
    down for a lying one), not by a robot on the floor below a standing goal; the joint-only test keeps 3/3."""
    goals = np.random.default_rng(1).uniform(-1, 1, (3, N))
    q = np.repeat(goals[:, None], 30, axis=1)
    root = np.full((3, 30, 3), STANDING)
    root[1:, :, 2] = 0.15  # worlds 1 and 2 lie on the floor
    standing, floored, lying = reach(q, goals, root=root, goal_height=np.array([STANDING, STANDING, 0.15]))
    assert standing.reached and standing.time_to_reach == 0 and not standing.fell
    assert not floored.reached and floored.reached_joints_only and floored.time_to_reach is None
    assert floored.fell and floored.first_fall_step == 0 and not floored.final_upright
    assert floored.final_root_height_err == pytest.approx(STANDING - 0.15)
    assert lying.reached and not lying.goal_upright and not lying.fell  # lying is that goal, not a fall
    summary = aggregate_goals([standing, floored, lying])
    assert (summary["reached"], summary["reached_joints_only"], summary["falls"]) == (2, 3, 1)

    # at the goal while standing, then down from step 10: passing the pose on the way to the floor is no success;
    # a robot at the goal for steps 3-5 and from step 12 on has reached it at step 12, where it stays
    passing = np.full((2, 30, 3), STANDING)
    passing[0, 10:, 2] = 0.15
    away = q[:2].copy()
    away[1, :3] += 0.5
    away[1, 6:12] += 0.5
    fell, settled = reach(away, goals[:2], root=passing)
    assert not fell.reached and fell.reached_joints_only and fell.time_to_reach_joints_only == 0
    assert fell.first_fall_step == 10 and fell.time_to_fall_s == pytest.approx(11 * DT)
    assert settled.reached and settled.time_to_reach == 12 and settled.time_to_reach_joints_only == 3


def test_a_g1_lying_in_its_default_pose_reaches_no_standing_goal(robot, sim):
    """A real MuJoCo G1 dropped on its back in the default pose, holding it with zero actions for 1 s, is
    within the joint threshold of the standing default pose but does not reach it; one standing does."""
    from ufo_core.env import quat as quat_ops
    from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
    from ufo_core.env.humanoid import HumanoidEnv

    env = HumanoidEnv(robot, EnvConfig(num_envs=2, backend="mujoco", threads=1, noise=ObservationNoise(enabled=False),
                                       domain_rand=DomainRandomization.off()), sim=sim)
    ids = torch.arange(2)
    env.reset_to(ids)
    qpos = env.default_qpos.expand(2, -1).clone()
    qpos[1, 3:7] = quat_ops.multiply(quat_ops.about_x(torch.tensor([-torch.pi / 2])), qpos[1:2, 3:7])[0]
    qpos[1, 2] = 0.2
    env.backend.set_state(ids, qpos, torch.zeros(2, env.sim.model.nv))
    frames = []
    for _ in range(50):
        env.step(torch.zeros(2, env.spec.num_joints))
        frames.append(env.backend.state().qpos.clone())
    traj = torch.stack(frames, dim=1).double()
    default = env.default_qpos.double()[env.qpos_addr].expand(2, -1)
    standing, lying = goal_reaching(traj[:, :, env.qpos_addr], default, root=traj[:, :, :3],
                                    goal_root_height=torch.full((2,), env.spec.standing_height),
                                    standing_height=env.spec.standing_height, dt=env.dt,
                                    root_quat=traj[:, :, 3:7], goal_root_quat=env.default_qpos[3:7].expand(2, -1))
    assert float(traj[1, -1, 2]) < 0.3 and lying.final_mae < 0.1  # on the floor, joints near the default pose
    assert lying.reached_joints_only and not lying.reached and lying.fell and lying.upright_share == 0.0
    assert lying.final_root_tilt_err > 1.0
    assert standing.reached and standing.time_to_reach == 0 and standing.upright_share > 0.9
