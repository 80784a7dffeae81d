"""`ufo train` as a user runs it (real subprocesses): a small FB run writes the documented run folder, a bad
override is a one-line error naming the field, and `--resume` extends the run from its latest checkpoint."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

from ufo_core.train.run_log import read_metrics

SMALL = ["--set", "env.threads=2", "--set", "train.seed_steps=256", "--set", "train.update_every=128",
         "--set", "train.num_updates=1", "--set", "train.buffer_size=4096", "--set", "train.log_every=256",
         "--set", "train.checkpoint_every=512", "--set", "agent.batch_size=64", "--set", "agent.forward.hidden=32",
         "--set", "agent.critic.hidden=32", "--set", "agent.aux_critic.hidden=32", "--set", "agent.actor.hidden=32",
         "--set", "agent.rollout_expert_length=20", "--set", "agent.update_z_every_step=10"]


def _ufo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "UFO_CACHE_DIR": str(cwd / "cache"), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "ufo_core", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def test_train_writes_the_run_folder_and_resume_extends_it(tmp_path):
    result = _ufo("train", "--algo", "fb", "--robot", "g1", "--preset", "tiny", "--num-envs", "4",
                  "--env-steps", "512", "--seed", "3", "--out", "run", *SMALL, cwd=tmp_path)
    assert result.returncode == 0, result.stderr + result.stdout
    run = tmp_path / "run"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["env"]["num_envs"] == 4 and cfg["train"]["seed"] == 3 and cfg["agent"]["forward"]["hidden"] == 32
    assert cfg["agent"]["z_dim"] == 32  # from the tiny preset
    assert (run / "checkpoints" / "latest").read_text().strip() == "step_000000000512"
    assert (run / "report.md").read_text().startswith("# fb on g1")
    assert (run / "learning_curves.png").is_file() and any((run / "tensorboard").iterdir())
    assert [r["env_steps"] for r in read_metrics(run / "metrics.csv")] == [0, 256, 512]  # 0: the untrained policy
    assert "0 steps  eval: falls" in result.stdout

    result = _ufo("train", "--resume", "run", "--env-steps", "768", cwd=tmp_path)
    assert result.returncode == 0, result.stderr + result.stdout
    assert "resumed at env step 512" in result.stdout
    assert [r["env_steps"] for r in read_metrics(run / "metrics.csv")] == [0, 256, 512, 768]  # not evaluated again
    assert "eval: falls" not in result.stdout
    assert yaml.safe_load((run / "config.yaml").read_text())["train"]["env_steps"] == 768


def test_bad_override_names_the_field(tmp_path):
    result = _ufo("train", "--algo", "fb", "--preset", "tiny", "--set", "agent.lr_f=fast", "--out", "run",
                  cwd=tmp_path)
    assert result.returncode == 2
    assert "agent.lr_f" in result.stderr and "Traceback" not in result.stderr
    result = _ufo("train", "--algo", "fb", "--preset", "huge", "--out", "run", cwd=tmp_path)
    assert result.returncode == 2 and "paper" in result.stderr and "tiny" in result.stderr


def test_train_warns_at_start_of_a_run_that_cannot_learn(tmp_path):
    """TeCH for 64 env steps: inside both the seed phase (1,024) and TE-only pretraining (4,096)."""
    result = _ufo("train", "--algo", "tech", "--robot", "g1", "--preset", "tiny", "--num-envs", "4",
                  "--env-steps", "64", "--out", "run", "--set", "train.eval_every=0", "--set", "env.threads=2",
                  "--set", "train.tensorboard=false", cwd=tmp_path)
    assert result.returncode == 0, result.stderr + result.stdout
    lines = result.stdout.splitlines()
    warnings = [i for i, line in enumerate(lines) if line.startswith("warning: ")]
    assert len(warnings) == 2 and warnings[-1] < next(i for i, line in enumerate(lines) if "steps/s" in line)
    flat = " ".join(result.stdout.split())  # the console wraps long lines
    assert "this run makes no update" in lines[warnings[0]] and "TE-only pretraining" in flat
    assert "ScheduleWarning" not in result.stderr  # said once, by the command
    assert "this run makes no update" in (tmp_path / "run" / "report.md").read_text()
