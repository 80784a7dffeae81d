"""Training-time tracking evaluation: the reference's EMD → priority map, evaluation rows in the run log,
sampler priorities that follow each clip's EMD within its dataset, and an exact resume across evaluations
(the priorities travel with the checkpoint)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.test_trainer import comparable, small_config
from ufo_core.eval.episodes import agent_policy
from ufo_core.eval.metrics import FallCriteria
from ufo_core.train.tracking_eval import TrainingEval, emd_priorities
from ufo_core.train.trainer import Trainer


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
    assert [int(r["env_steps"]) for r in evaluated] == [512, 1024, 1536]
    assert all(math.isfinite(r[k]) for r in evaluated for k in ("eval/mae", "eval/emd", "eval/fall_rate"))

    # the sampler's priorities are exactly 2^(2·clip(EMD)) of each clip's mean segment EMD, recomputed here by a
    # fresh evaluation of the same (deterministic) policy without domain randomisation
    fresh = TrainingEval(straight.env, cfg.train.model_copy(update={"prioritize": False}), straight.device)
    z = fresh.episodes.latents(straight.agent, straight.device)
    results, _, _ = fresh.episodes.score(agent_policy(straight.agent), z, straight.device, FallCriteria())
    ids, emd = fresh.episodes.clip_means(results, "emd")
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
    assert comparable(tail) == comparable([r for r in rows if r["env_steps"] > 1024])
    np.testing.assert_array_equal(resumed.env.sampler.priorities, straight.env.sampler.priorities)
