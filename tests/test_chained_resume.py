"""A run continued across commands, as `benchmarks/chained_run.sh` does on the GPU machine: N steps in one go
and the same N in pieces, each piece ended by the step budget or the wall-clock budget and resumed from its
checkpoint, give the same losses and the same final weights, bit for bit (seeded, on the CPU)."""

from __future__ import annotations

from pathlib import Path

import torch

from tests.test_trainer import comparable, small_config
from ufo_core.train.run_log import read_metrics
from ufo_core.train.trainer import Trainer

TOTAL = 2048


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in trainer.agent.nets.state_dict().items()}


def _assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, different[:5]


def _resume(run_dir: Path, env_steps: int, **train) -> Trainer:
    cfg, agent = small_config(env_steps)
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update=train)})
    trainer = Trainer(cfg, run_dir, agent)
    assert trainer.restore(run_dir) is True, "the checkpoint should hold the replay: an exact resume"
    trainer.run()
    return trainer


def test_half_then_half_equals_one_go(tmp_path: Path) -> None:
    cfg, agent = small_config(TOTAL)
    straight = Trainer(cfg, tmp_path / "straight", agent)
    rows = straight.run()
    shares = [r["rollout/joints_beyond_soft_limits"] for r in rows if "rollout/joints_beyond_soft_limits" in r]
    assert shares and all(0.0 <= v <= 1.0 for v in shares)
    half_cfg, _ = small_config(TOTAL // 2)
    Trainer(half_cfg, tmp_path / "pieces", agent).run()
    resumed = _resume(tmp_path / "pieces", TOTAL)
    assert resumed.progress.env_steps == straight.progress.env_steps == TOTAL
    assert resumed.progress.updates == straight.progress.updates
    assert comparable(read_metrics(tmp_path / "pieces" / "metrics.csv")) == \
        comparable(read_metrics(tmp_path / "straight" / "metrics.csv"))
    _assert_same_weights(_weights(straight), _weights(resumed))


def test_a_piece_ended_by_the_clock_resumes_exactly(tmp_path: Path) -> None:
    """The wall-clock stop lands between log rows (after the first vector step here); its extra row differs
    from the straight run's rows, the updates and the weights do not."""
    cfg, agent = small_config(TOTAL)
    straight = Trainer(cfg, tmp_path / "straight", agent)
    straight.run()
    clock_cfg, _ = small_config(TOTAL, "train.max_seconds=0.001")
    first = Trainer(clock_cfg, tmp_path / "pieces", agent)
    first.run()
    assert 0 < first.progress.env_steps < TOTAL
    resumed = _resume(tmp_path / "pieces", TOTAL, max_seconds=None)
    assert resumed.progress.updates == straight.progress.updates
    _assert_same_weights(_weights(straight), _weights(resumed))
    last = read_metrics(tmp_path / "pieces" / "metrics.csv")[-1]
    assert comparable([last]) == comparable(read_metrics(tmp_path / "straight" / "metrics.csv")[-1:])
