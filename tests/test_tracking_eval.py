"""Training-time tracking evaluation: the reference's EMD → priority map, evaluation rows in the run log
(the first before any step, with the default-pose baseline, in metrics.csv, TensorBoard and the run report),
sampler priorities that follow each 10 s window's EMD within its dataset, an exact resume across evaluations (the
priorities travel with the checkpoint) that does not evaluate step 0 again, and the schedule warnings of runs
that make no update or end inside an agent's warm-up phase."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.test_trainer import comparable, small_config
from ufo_core.eval.episodes import agent_policy
from ufo_core.eval.metrics import FallCriteria
from ufo_core.registry import get_registry
from ufo_core.train.config import resolve_run_config
from ufo_core.train.run_log import read_metrics
from ufo_core.train.tracking_eval import TrainingEval, emd_priorities
from ufo_core.train.trainer import ScheduleWarning, Trainer, planned_updates, schedule_warnings


def test_priorities_are_two_to_the_twice_clipped_emd():
    emd = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 7.0])
    np.testing.assert_allclose(emd_priorities(emd), [2.0, 2.0, 4.0, 8.0, 16.0, 16.0])


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_evaluation_logs_sets_priorities_and_resumes_exactly(tmp_path: Path):
    extra = ("train.eval_every=512", "train.eval_segments=6")
    cfg, agent = small_config(1536, *extra)
    straight = Trainer(cfg, tmp_path / "straight", agent)
    rows = straight.run()
    evaluated = [r for r in rows if "eval/mae" in r]
    assert [int(r["env_steps"]) for r in evaluated] == [0, 512, 1024, 1536]  # step 0: before the first step
    assert all(math.isfinite(r[k]) for r in evaluated for k in ("eval/mae", "eval/emd", "eval/fall_rate",
                                                                 "eval/time_to_fall_s", "eval/upright_share",
                                                                 "eval/root_height_err", "eval/root_rot_err"))

    # the sampler's priorities are exactly 2^(2·clip(EMD)) of each 10 s window's EMD (an evaluated segment is a
    # sampler window), recomputed here by a fresh evaluation of the same (deterministic) policy without domain
    # randomisation
    fresh = TrainingEval(straight.env, cfg.train.model_copy(update={"prioritize": False}), straight.device)
    windows = straight.env.library.windows(straight.env.clips)
    ids = fresh.window_ids
    for seg, w in zip(fresh.episodes.segments, ids, strict=True):
        assert (seg.clip, seg.start, seg.length) == (windows.clip[w], windows.start[w], windows.length[w])
    z = fresh.episodes.latents(straight.agent, straight.device)
    results, _, _ = fresh.episodes.score(agent_policy(straight.agent), z, straight.device, FallCriteria())
    emd = np.array([r.emd for r in results])
    np.testing.assert_allclose(straight.env.sampler.priorities[ids], emd_priorities(emd), rtol=1e-6)
    assert np.all(straight.env.sampler.priorities[ids] >= 2.0)  # set (they start at 1)

    # stop at 1024, resume to 1536: the same rows (evaluations included) and the same priorities
    half_cfg, _ = small_config(1024, *extra)
    half = Trainer(half_cfg, tmp_path / "resumed", agent)
    half.run()
    at_1024 = half.env.sampler.priorities.copy()
    assert not np.allclose(at_1024, 1.0)
    resumed = Trainer(cfg, tmp_path / "resumed", agent)
    assert resumed.restore(tmp_path / "resumed")
    np.testing.assert_array_equal(resumed.env.sampler.priorities, at_1024)
    tail = resumed.run()
    assert comparable(tail) == comparable([r for r in rows if r["env_steps"] > 1024])  # no second step-0 row
    np.testing.assert_array_equal(resumed.env.sampler.priorities, straight.env.sampler.priorities)
    assert [r["env_steps"] for r in read_metrics(tmp_path / "resumed" / "metrics.csv")].count(0.0) == 1
    assert straight.progress.updates == planned_updates(cfg) > 0

    # the run report: the latest evaluation beside the untrained policy and the default pose, in words
    report = (tmp_path / "straight" / "report.md").read_text()
    assert "| metric | default pose | untrained (step 0) | policy at 1,536 env steps |" in report
    assert "\nAt 1,536 env steps the policy falls " in report and ". It is upright in " in report
    assert "the untrained policy (" in report
    assert "Too short to judge: 1,536 env steps" in report


def test_a_fresh_run_evaluates_before_its_first_step(tmp_path: Path):
    """One vector step (8 env steps) with the tiny preset's evaluation: the first row is the evaluation of the
    untrained policy at env step 0, with the default pose beside it, in metrics.csv and TensorBoard; it sets
    the sampler's priorities; the run makes no update, which the trainer warns of and the report says."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg, agent = small_config(8, "train.tensorboard=true")
    with pytest.warns(ScheduleWarning, match="this run makes no update"):
        trainer = Trainer(cfg, tmp_path, agent)
    rows = trainer.run()
    first = rows[0]
    assert [r["env_steps"] for r in rows] == [0, 8] and first["updates"] == 0
    assert read_metrics(tmp_path / "metrics.csv")[0] == first
    for key in ("fall_rate", "time_to_fall_s", "time_to_fall_median_s", "upright_share", "root_height_err",
                "root_rot_err", "mae", "emd"):
        assert math.isfinite(first[f"eval/{key}"]) and math.isfinite(first[f"baseline/default_pose/{key}"])
    assert 0 <= first["eval/fall_rate"] <= 1 and 0 <= first["eval/upright_share"] <= 1
    assert 0 < first["eval/time_to_fall_s"] <= 10.0 and first["eval/segments"] == 2
    assert not np.allclose(trainer.env.sampler.priorities, 1.0)  # scored before the first reset
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert [e.step for e in events.Scalars("eval/time_to_fall_s")] == [0]
    assert [e.step for e in events.Scalars("baseline/default_pose/upright_share")] == [0]
    report = (tmp_path / "report.md").read_text()
    assert "this run makes no update" in report and "| metric | default pose | untrained (step 0) |" in report
    assert "Too short to judge: 8 env steps" in report
    assert (tmp_path / "learning_curves.png").stat().st_size > 10_000


def tiny(algo: str, *sets: str):
    agent = get_registry().agent(algo)
    return resolve_run_config(algo=algo, robot="g1", preset="tiny", presets=agent.presets(),
                              agent_config=agent.Config, sets=list(sets)), agent


def test_schedule_warnings_name_a_run_without_updates_and_a_warm_up_longer_than_the_run():
    """FB tiny: 16 worlds, 2,048 seed steps, a round of updates per 256 transitions; TeCH tiny: 1,024 seed steps
    and 4,096 transitions of TE-only pretraining (its `warmup_phases`)."""
    cfg, fb = tiny("fb", "train.env_steps=2048")
    assert planned_updates(cfg) == 0
    [warning] = schedule_warnings(cfg, fb)
    assert warning.startswith("this run makes no update") and "train.seed_steps 2,048" in warning
    assert "--env-steps to at least 2,304" in warning
    cfg, fb = tiny("fb", "train.env_steps=2290")  # 2,304 after the last whole vector step: one round
    assert planned_updates(cfg) == 4 and schedule_warnings(cfg, fb) == []
    assert "train.num_updates is 0" in schedule_warnings(tiny("fb", "train.num_updates=0")[0], fb)[0]

    cfg, tech = tiny("tech", "train.env_steps=3000")
    [warning] = schedule_warnings(cfg, tech)
    assert "TE-only pretraining (agent.te_pretrain_env_steps" in warning and "4,096" in warning and "3,008" in warning
    assert schedule_warnings(tiny("tech", "train.env_steps=4096")[0], tech) == []
    two_ranks = schedule_warnings(tiny("tech", "train.env_steps=6000")[0], tech, world_size=2)
    assert len(two_ranks) == 1 and "per rank (2 ranks)" in two_ranks[0]
    assert len(schedule_warnings(tiny("tech", "train.env_steps=512")[0], tech)) == 2  # both
