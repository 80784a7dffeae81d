"""The trainer with the real FB agent on the real G1 environment (CPU): finite metrics and a falling FB loss,
a run folder with the documented layout, and a crashed-then-resumed run that continues exactly like an
uninterrupted seeded one."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from ufo_core.registry import get_registry
from ufo_core.train.checkpoint import resolve_checkpoint
from ufo_core.train.config import resolve_run_config
from ufo_core.train.run_log import read_metrics
from ufo_core.train.trainer import NonFiniteError, Trainer

#: A small FB on 8 worlds: seconds per thousand steps on 2 cores; the tiny preset's training-time evaluation
#: (at step 0 here: these runs are shorter than its eval_every) on 2 segments.
SMALL = [
    "env.num_envs=8", "env.threads=2",
    "train.seed_steps=512", "train.update_every=128", "train.num_updates=2", "train.buffer_size=8192",
    "train.log_every=256", "train.checkpoint_every=1024", "train.tensorboard=false", "train.eval_segments=2",
    "agent.batch_size=64", "agent.forward.hidden=64", "agent.critic.hidden=64", "agent.aux_critic.hidden=64",
    "agent.actor.hidden=64", "agent.backward.hidden=64", "agent.discriminator.hidden=64",
    "agent.rollout_expert_length=40", "agent.update_z_every_step=20",
]


def small_config(env_steps: int, *extra: str):
    agent = get_registry().agent("fb")
    return resolve_run_config(algo="fb", robot="g1", preset="tiny", presets=agent.presets(), agent_config=agent.Config,
                              sets=[*SMALL, f"train.env_steps={env_steps}", *extra]), agent


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


class Crash(Exception):
    pass


def test_run_folder_finite_falling_loss_and_exact_resume_after_a_crash(tmp_path: Path):
    cfg, agent = small_config(3072)
    straight = Trainer(cfg, tmp_path / "straight", agent).run()
    assert all(math.isfinite(v) for r in straight for v in r.values())
    fb = [r["train/fb_loss"] for r in straight if "train/fb_loss" in r]
    assert len(fb) >= 8
    assert sum(fb[-3:]) / 3 < 0.75 * sum(fb[:2]) / 2, fb
    assert (tmp_path / "straight" / "learning_curves.png").stat().st_size > 10_000
    latest = resolve_checkpoint(tmp_path / "straight")
    assert latest.name == "step_000000003072"
    assert {p.name for p in latest.iterdir()} == {"agent.json", "agent.safetensors", "trainer.json",
                                                  "trainer.safetensors", "replay.json", "replay.safetensors",
                                                  "config.yaml", "checkpoint.json"}
    assert len(list((tmp_path / "straight" / "checkpoints").glob("step_*"))) == cfg.train.keep_checkpoints

    crashed_dir = tmp_path / "crashed"

    def crash_after_checkpoint(row):
        if row["env_steps"] >= 1280:  # one row past the checkpoint at 1024: that row must be dropped on resume
            raise Crash

    with pytest.raises(Crash):
        Trainer(cfg, crashed_dir, agent).run(on_row=crash_after_checkpoint)
    assert resolve_checkpoint(crashed_dir).name == "step_000000001024"
    assert read_metrics(crashed_dir / "metrics.csv")[-1]["env_steps"] == 1280
    resumed = Trainer(cfg, crashed_dir, agent)
    assert resumed.restore(crashed_dir) is True
    assert resumed.progress.env_steps == 1024
    resumed.run()
    assert comparable(read_metrics(crashed_dir / "metrics.csv")) == comparable(straight)


def test_terminations_reach_the_replay_with_their_final_observations(tmp_path: Path):
    """With fall terminations on (root below 0.9 of standing height: lying starts end at once, standing ones
    within about a second), terminated transitions are kept, sampled as terminated, and learnt from."""
    cfg, agent = small_config(1024, "env.fall_height_fraction=0.9")
    trainer = Trainer(cfg, tmp_path / "run", agent)
    rows = trainer.run()
    assert all(math.isfinite(v) for r in rows for v in r.values())
    replay = trainer.replay
    stored_rows = int(replay.fields["terminated"].sum())
    linked = int((replay.terminal_slot >= 0).sum())
    assert stored_rows > 0 and linked == min(stored_rows, replay.terminal_capacity)
    sample = replay.sample(2048, generator=torch.Generator().manual_seed(0), next_keys=("obs/state",))
    assert sample["terminated"].any()


def test_resume_without_replay_is_reported_approximate(tmp_path: Path):
    cfg, agent = small_config(1024, "train.checkpoint_buffer=false")
    Trainer(cfg, tmp_path, agent).run()
    checkpoint = resolve_checkpoint(tmp_path)
    assert not (checkpoint / "replay.json").exists()
    resumed = Trainer(cfg.model_copy(update={"train": cfg.train.model_copy(update={"env_steps": 1536})}),
                      tmp_path, agent)
    assert resumed.restore(tmp_path) is False
    rows = resumed.run()
    assert rows and rows[-1]["env_steps"] == 1536


def test_a_non_finite_update_stops_the_run_naming_the_tensor_before_any_checkpoint(tmp_path: Path):
    cfg, agent = small_config(2048, "train.checkpoint_every=2048")
    trainer = Trainer(cfg, tmp_path, agent)

    def poison(row):
        if row["updates"] > 0:  # corrupt one actor weight the way a blown-up update would
            with torch.no_grad():
                next(trainer.agent.nets.actor.parameters()).view(-1)[0] = float("nan")

    with pytest.raises(NonFiniteError, match="actor"):
        trainer.run(on_row=poison)
    report = json.loads((tmp_path / "nonfinite.json").read_text())
    assert report["non_finite_metrics"] and any(name.startswith("nets.actor") for name in report["non_finite_tensors"])
    assert not (tmp_path / "checkpoints").exists()


def test_sigkill_then_resume_matches_an_uninterrupted_run(tmp_path: Path):
    """A real `ufo train` process killed with SIGKILL after its first checkpoint, then `--resume`d."""
    args = ["train", "--algo", "fb", "--robot", "g1", "--preset", "tiny", "--env-steps", "3072", "--seed", "5",
            *(x for s in SMALL for x in ("--set", s)), "--set", "train.tensorboard=false"]
    env = {**os.environ, "UFO_CACHE_DIR": str(tmp_path / "cache")}
    run = lambda *a, **kw: subprocess.run([sys.executable, "-m", "ufo_core", *a], cwd=tmp_path, env=env,  # noqa: E731
                                          capture_output=True, text=True, timeout=600, **kw)
    assert run(*args, "--out", "straight").returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "ufo_core", *args, "--out", "killed"], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest = tmp_path / "killed" / "checkpoints" / "latest"
    deadline = time.monotonic() + 600
    while not latest.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert latest.read_text().strip() == "step_000000001024", "the kill should land between checkpoints"
    resumed = run("train", "--resume", "killed")
    assert resumed.returncode == 0, resumed.stderr
    assert comparable(read_metrics(tmp_path / "killed" / "metrics.csv")) == \
        comparable(read_metrics(tmp_path / "straight" / "metrics.csv"))


def test_max_seconds_stops_after_the_vector_step_that_passes_it_with_a_row_and_a_checkpoint(tmp_path: Path):
    # 8 worlds: one vector step is 8 env steps, well before the first regular log row (256)
    cfg, agent = small_config(4096, "train.max_seconds=0.001")
    rows = Trainer(cfg, tmp_path / "run", agent).run()
    assert [int(r["env_steps"]) for r in rows] == [0, 8]  # the step-0 evaluation, then one vector step
    assert resolve_checkpoint(tmp_path / "run").name == "step_000000000008"


@pytest.mark.parametrize("overlap", [True, False])
def test_overlapped_collection_updates_before_storing_and_keeps_the_schedule(tmp_path: Path, overlap: bool):
    """With `train.overlap_collection` a vector step's updates are launched before its transitions are stored
    (so a CPU simulator can step while the GPU learns); without it, after, as the reference does. Either way
    the run makes exactly the planned number of updates."""
    from ufo_core.train.trainer import planned_updates

    cfg, agent = small_config(1024, f"train.overlap_collection={str(overlap).lower()}", "train.eval_every=0")
    trainer = Trainer(cfg, tmp_path, agent)
    seen: list[tuple[int, int]] = []  # (env steps counted so far, transitions stored) at each update
    update = trainer.replicas.update

    def spying(replay):
        seen.append((trainer.progress.env_steps, len(replay)))
        return update(replay)

    trainer.replicas.update = spying
    trainer.run()
    assert trainer.progress.updates == len(seen) == planned_updates(cfg) > 0
    worlds = cfg.env.num_envs
    # the counter moves with the store; overlapped, the updates of a step see neither yet
    assert all(stored == steps for steps, stored in seen), seen
    # the first round is due at the vector step that crosses the first multiple of update_every after the
    # seed phase (640 here); overlapped, its updates see the replay as it was before that step
    due = (cfg.train.seed_steps // cfg.train.update_every + 1) * cfg.train.update_every
    assert seen[0][0] == (due - worlds if overlap else due), seen
