"""A sampler from a plugin trains: registered through the plugin hooks (in memory, by a registry of its own that
checks it against the Sampler protocol), chosen with `env.sampler`, it draws every reset of a tiny FB run on the
real G1 environment, its probabilities steer the expert windows, and its state goes into the checkpoint."""

from __future__ import annotations

import math
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from tests.test_trainer import small_config
from ufo_core.registry import PluginRecord, Registry, get_registry, hookimpl
from ufo_core.train.checkpoint import load_part, resolve_checkpoint
from ufo_core.train.trainer import Trainer


class LastWindowSampler:
    """Written against the Sampler protocol only: every draw is the last window (of the last clip)."""

    name: ClassVar[str] = "last-window"

    def __init__(self, clip_dataset: Sequence[int], dataset_weights: Sequence[float], *, seed: int) -> None:
        self.priorities = np.ones(len(clip_dataset))
        self.drawn: list[int] = []

    def sample(self, n: int) -> np.ndarray:
        out = np.full(n, self.priorities.size - 1)
        self.drawn += out.tolist()
        return out

    def update_priorities(self, clip_ids: np.ndarray, priorities: np.ndarray) -> None:
        self.priorities[clip_ids] = priorities

    def probabilities(self) -> np.ndarray:
        return np.eye(self.priorities.size)[-1]

    def state_dict(self) -> dict[str, Any]:
        return {"priorities": self.priorities.copy(), "draws": len(self.drawn)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.priorities = np.asarray(state["priorities"], dtype=float).copy()


@pytest.fixture
def registered(monkeypatch) -> type[LastWindowSampler]:
    plugin = types.ModuleType("ufo_test_sampler")
    plugin.ufo_samplers = hookimpl(lambda: [LastWindowSampler])
    own, record = Registry(), PluginRecord(name="test-sampler", module="tests", distribution="ufo-test", version="0")
    own.add(plugin, record)
    assert record.ok and record.registered == {"samplers": ["last-window"]}, record.errors
    monkeypatch.setitem(get_registry().items["samplers"], "last-window", own.sampler("last-window"))
    return LastWindowSampler


def test_a_plugin_sampler_draws_every_reset_of_a_training_run(registered, tmp_path: Path):
    # one update round after a 128-step seed phase, without the training-time evaluation (seconds on 2 cores)
    cfg, agent = small_config(
        256, "env.sampler=last-window", "train.seed_steps=128", "train.num_updates=1", "train.eval_every=0"
    )
    trainer = Trainer(cfg, tmp_path / "run", agent)
    sampler = trainer.env.sampler
    assert type(sampler) is registered and sampler.priorities.size > 1  # several windows to choose from
    rows = trainer.run()
    assert all(math.isfinite(v) for r in rows for v in r.values()) and rows[-1]["updates"] > 0
    # resets: the first of every world, and those after episode ends; all from the last window
    last = sampler.priorities.size - 1
    assert len(sampler.drawn) >= cfg.env.num_envs and set(sampler.drawn) == {last}
    saved = load_part(resolve_checkpoint(tmp_path / "run"), "trainer", "cpu")["env"]["sampler"]
    assert saved["draws"] == len(sampler.drawn)
