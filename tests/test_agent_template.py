"""The agent protocol is enough for a third party: the example algorithm package (examples/ufo-agent-template,
GCSL) is built into a wheel, installed into a folder of its own, listed by `ufo plugins` there (and only there),
and trained, checkpointed and resumed by a real `ufo train` process; a resumed run matches an uninterrupted one.

The wheel goes into `--target` folder put on PYTHONPATH rather than into a venv: the test runs inside a venv
itself, and `venv --system-site-packages` would see the base interpreter's packages, not this venv's. The
template is copied before building, because pip builds a local folder in place (build/, *.egg-info)."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import torch
import yaml

from tests.plugin_install import install_wheel, installed_here, run_ufo, ufo_command
from ufo_core.errors import UfoError
from ufo_core.protocols import Agent
from ufo_core.registry import get_registry
from ufo_core.registry.conformance import contract_violations
from ufo_core.train.config import RunConfig
from ufo_core.train.run_log import read_metrics
from ufo_core.train.trainer import Trainer

TEMPLATE = Path(__file__).resolve().parents[1] / "examples" / "ufo-agent-template"
PROJECT = tomllib.loads((TEMPLATE / "pyproject.toml").read_text())["project"]
DIST, VERSION, ALGO = PROJECT["name"], PROJECT["version"], "gcsl"

# A few hundred env steps with 4 worlds and 32-wide networks: rows every 128 steps, updates from step 128.
SMALL = ["--robot", "g1", "--preset", "tiny", "--num-envs", "4", "--seed", "3",
         "--set", "env.threads=1", "--set", "train.tensorboard=false", "--set", "train.seed_steps=128",
         "--set", "train.update_every=64", "--set", "train.num_updates=4", "--set", "train.buffer_size=2048",
         "--set", "train.log_every=128", "--set", "train.checkpoint_every=256", "--set", "agent.batch_size=64",
         "--set", "agent.actor.hidden=32", "--set", "agent.encoder.hidden=32", "--set", "agent.z_buffer_size=64",
         "--set", "agent.update_z_every_step=10"]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The template built into a wheel and installed (not editable) into a folder of its own."""
    return install_wheel(TEMPLATE, tmp_path_factory.mktemp("template"))


def test_plugins_lists_the_agent_where_it_is_installed_only(site, tmp_path):
    bare = run_ufo("plugins", cwd=tmp_path)
    assert bare.returncode == 0, bare.stderr
    assert (DIST in bare.stdout) == installed_here(DIST)  # listed without the wheel's folder only if installed here
    result = run_ufo("plugins", cwd=tmp_path, site=site)
    assert result.returncode == 0, result.stderr
    (line,) = [ln for ln in result.stdout.splitlines() if DIST in ln]  # once, even when also installed here
    assert f"{DIST} {VERSION}" in line and "ufo_gcsl.plugin" in line and "BROKEN" not in line
    assert f"agents: {ALGO}" in result.stdout


@pytest.fixture(scope="module")
def trained(site, tmp_path_factory) -> Path:
    """A run trained to 512 env steps and resumed to 768, beside (run concurrently) an unbroken 768-step run."""
    root = tmp_path_factory.mktemp("runs")
    straight = subprocess.Popen(**ufo_command("train", "--algo", ALGO, "--env-steps", "768", "--out", "straight",
                                           *SMALL, cwd=root, site=site),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        first = run_ufo("train", "--algo", ALGO, "--env-steps", "512", "--out", "run", *SMALL, cwd=root, site=site)
        assert first.returncode == 0, first.stderr + first.stdout
        assert "bc_loss" in first.stdout  # the agent's headline metric is printed per row
        assert [r["env_steps"] for r in read_metrics(root / "run" / "metrics.csv")] == [0, 128, 256, 384, 512]
        resumed = run_ufo("train", "--resume", "run", "--env-steps", "768", cwd=root, site=site)
        assert resumed.returncode == 0, resumed.stderr + resumed.stdout
        assert "resumed at env step 512" in resumed.stdout
        out, _ = straight.communicate(timeout=300)
        assert straight.returncode == 0, out
    finally:
        if straight.poll() is None:
            straight.kill()
            straight.wait()
    return root


def test_train_writes_the_run_folder_and_resume_continues_it_exactly(trained):
    run = trained / "run"
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == ALGO and cfg["train"]["env_steps"] == 768
    assert cfg["agent"]["z_dim"] == 32 and cfg["agent"]["actor"]["hidden"] == 32  # tiny preset, then --set
    latest = (run / "checkpoints" / "latest").read_text().strip()
    assert latest == "step_000000000768" and (run / "checkpoints" / latest / "agent.safetensors").is_file()
    assert (run / "report.md").read_text().startswith(f"# {ALGO} on g1")
    assert (run / "learning_curves.png").is_file()

    rows = read_metrics(run / "metrics.csv")
    assert [r["env_steps"] for r in rows] == [0, 128, 256, 384, 512, 640, 768]
    assert "eval/fall_rate" in rows[0]  # step 0: the training-time evaluation of the untrained agent
    assert "train/bc_loss" not in rows[1]  # seed phase: no updates yet
    losses = [r["train/bc_loss"] for r in rows[2:]]
    assert all(math.isfinite(v) and v > 0 for v in losses) and len(set(losses)) == len(losses)
    assert [r["updates"] for r in rows] == [0, 0, 8, 16, 24, 32, 40]
    # the agent's state_dict holds everything: the resumed run is the uninterrupted one (seeded CPU run)
    straight = read_metrics(trained / "straight" / "metrics.csv")
    for key in ("train/bc_loss", "train/goal_offset", "rollout/root_height"):
        assert [r.get(key, math.nan) for r in rows] == pytest.approx([r.get(key, math.nan) for r in straight],
                                                                     rel=1e-6, nan_ok=True), key


def test_the_trained_agent_answers_the_protocol(site, trained, monkeypatch):
    get_registry()  # discovered before the wheel's folder is importable, so no other test sees the wheel's plugin
    monkeypatch.syspath_prepend(str(site))
    try:
        from ufo_gcsl.agent import GCSLAgent

        from ufo_core.errors import UnsupportedTaskError

        run = trained / "run"
        trainer = Trainer(RunConfig.load(run / "config.yaml"), run, GCSLAgent)
        agent, ctx = trainer.agent, trainer.ctx
        assert isinstance(agent, Agent)
        motion = {k: v[0] for k, v in trainer.expert.windows(1, 12).items()}  # 12 frames of one clip
        untrained = agent.infer_goal(motion)
        assert trainer.restore(run)  # with the replay buffer
        goal = agent.infer_goal(motion)
        d = agent.cfg.z_dim
        assert goal.shape == (12, d) and not torch.allclose(goal, untrained)
        torch.testing.assert_close(goal.norm(dim=-1), torch.full((12,), math.sqrt(d)))
        torch.testing.assert_close(agent.infer_tracking(motion), torch.cat([goal[1:], goal[-1:]]))
        with pytest.raises(UnsupportedTaskError, match="no reward prompting") as err:
            agent.infer_reward(motion, torch.zeros(12))
        assert isinstance(err.value, NotImplementedError) and isinstance(err.value, UfoError)
        assert contract_violations("agents", GCSLAgent) == []

        z = agent.rollout_latents(trainer.obs, trainer.env.episode_step)
        action = agent.act(trainer.obs, z)
        assert z.shape == (trainer.env.num_envs, d) and action.shape == (trainer.env.num_envs, ctx.action_dim)
        assert bool((action.abs() < 1).all())
        copy = GCSLAgent(agent.cfg, ctx)
        copy.load_state_dict(agent.state_dict())
        torch.testing.assert_close(copy.act(trainer.obs, z), action)
        torch.testing.assert_close(copy.infer_goal(motion), goal)
        # what `ufo export` writes: the deterministic act and infer_goal, as CPU copies
        modules = agent.export_modules()
        policy, encoder = modules["policy"], modules["encoder"]
        cpu = {k: v.cpu() for k, v in trainer.obs.items()}
        torch.testing.assert_close(policy(*[cpu[k] for k in policy.inputs if k != "z"], z.cpu()), action.cpu())
        torch.testing.assert_close(encoder(*[motion[k].cpu() for k in encoder.inputs]), goal.cpu())

        metrics = agent.update(trainer.replay)
        assert set(metrics) == {"bc_loss", "goal_offset"}
        assert all(v.ndim == 0 and bool(torch.isfinite(v)) for v in metrics.values())
    finally:
        for name in [m for m in sys.modules if m == "ufo_gcsl" or m.startswith("ufo_gcsl.")]:
            del sys.modules[name]
