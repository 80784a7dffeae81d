"""The TeCH agent through the core trainer on the real G1 environment (CPU, 8 worlds, small networks): finite
metrics in both phases, TE-only pretraining trains only φ and λ, the auxiliary critic's target follows the
critic after RL starts, λ and everything else survive a crash and resume exactly, and the inference tasks."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from ufo_tech.agent import TeCHAgent
from ufo_tech.losses import tracking_weights

from ufo_core.errors import UfoError, UnsupportedTaskError
from ufo_core.nn.layers import project_z
from ufo_core.train import trainer as trainer_module
from ufo_core.train.checkpoint import load_part, resolve_checkpoint
from ufo_core.train.config import resolve_run_config
from ufo_core.train.run_log import read_metrics
from ufo_core.train.trainer import Trainer

#: TE-only updates from 256 (seed steps) until the buffer holds 1024 transitions, RL updates after.
SMALL = [
    "env.num_envs=8", "env.threads=2",
    "train.seed_steps=256", "train.update_every=128", "train.num_updates=2", "train.buffer_size=4096",
    "train.log_every=256", "train.checkpoint_every=1024", "train.tensorboard=false",
    "agent.batch_size=64", "agent.z_dim=16", "agent.critic.hidden=32", "agent.aux_critic.hidden=32",
    "agent.actor.hidden=32", "agent.goal_encoder.hidden=32", "agent.discriminator.hidden=32",
    "agent.rollout_expert_length=40", "agent.te_pretrain_env_steps=1024", "agent.lr_dual=1e-2",
]
PRETRAIN_ROW = 768  # the last row whose updates were all TE-only
CHECKPOINT = 1024


@pytest.fixture(scope="module", autouse=True)
def fast_cpu_runs():
    """Keeps this module within its time budget on 2 shared cores, restored afterwards: one PyTorch thread (the
    simulator's threads and PyTorch's intra-op pool fight over the cores, 5× slower), and no learning-curve
    plots (the core's, tested with the core trainer; seconds per checkpoint with this many metrics)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(trainer_module, "plot_learning_curves", lambda *args, **kwargs: None)
        yield
    torch.set_num_threads(before)


def small_config(env_steps: int, *extra: str):
    return resolve_run_config(algo="tech", robot="g1", preset="tiny", presets=TeCHAgent.presets(),
                              agent_config=TeCHAgent.Config, sets=[*SMALL, f"train.env_steps={env_steps}", *extra])


def snapshot(agent: TeCHAgent) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.nets.state_dict().items()}


def changed(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], prefix: str) -> bool:
    keys = [k for k in a if k.startswith(prefix)]
    assert keys, prefix
    return any(not torch.equal(a[k], b[k]) for k in keys)


def comparable(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


class Crash(Exception):
    pass


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    cfg = small_config(1536)
    run_dir = tmp_path_factory.mktemp("straight")
    trainer = Trainer(cfg, run_dir, TeCHAgent)
    shots = {"init": snapshot(trainer.agent)}

    def on_row(row):
        if row["env_steps"] == PRETRAIN_ROW:
            shots["pretrain"] = snapshot(trainer.agent)
            shots["z_buffer_size"] = trainer.agent.z_buffer.size

    rows = trainer.run(on_row=on_row)
    return {"cfg": cfg, "dir": run_dir, "trainer": trainer, "rows": rows, **shots}


def test_metrics_are_finite_in_both_phases(straight):
    rows = straight["rows"]
    assert all(math.isfinite(v) for r in rows for v in r.values())
    by_step = {int(r["env_steps"]): r for r in rows}
    assert by_step[512]["train/te_only"] == 1.0 and by_step[PRETRAIN_ROW]["train/te_only"] == 1.0
    assert "train/critic_loss" not in by_step[PRETRAIN_ROW]
    last = by_step[1536]
    assert last["train/te_only"] == 0.0
    for key in ("te_loss", "te_slack", "dual_lambda", "progress_reward", "disc_loss", "critic_loss",
                "aux_critic_loss", "actor_loss", "q", "q_aux"):
        assert f"train/{key}" in last, key
    assert straight["trainer"].agent.rl_started


def test_te_pretraining_trains_only_phi_and_lambda(straight):
    init, pre = straight["init"], straight["pretrain"]
    assert changed(init, pre, "goal_encoder.")
    assert not torch.equal(init["log_lambda"], pre["log_lambda"])
    for net in ("actor.", "critic.online.", "critic.target.", "discriminator.", "aux_critic.online.",
                "aux_critic.target."):
        assert not changed(init, pre, net), net
    assert straight["z_buffer_size"] == 0  # no mixed latents before RL


def test_rl_updates_every_network_and_soft_update_the_aux_target(straight):
    pre, final = straight["pretrain"], snapshot(straight["trainer"].agent)
    for net in ("goal_encoder.", "actor.", "critic.online.", "critic.target.", "discriminator.", "aux_critic.online.",
                "aux_critic.target."):
        assert changed(pre, final, net), net
    # the aux target moved by Polyak steps only: it stays far closer to its start than the online aux critic
    key = next(k for k in final if k.startswith("aux_critic.online.") and k.endswith("weight") and final[k].dim() == 3)
    target = key.replace(".online.", ".target.")
    target_move = (final[target] - pre[target]).norm()
    online_move = (final[key] - pre[key]).norm()
    assert 0 < target_move < online_move


def test_crash_and_resume_continue_exactly_with_lambda_restored(straight, tmp_path: Path):
    cfg = straight["cfg"]

    def crash(row):
        if row["env_steps"] >= CHECKPOINT + 256:  # one row past the checkpoint: dropped on resume
            raise Crash

    with pytest.raises(Crash):
        Trainer(cfg, tmp_path, TeCHAgent).run(on_row=crash)
    checkpoint = resolve_checkpoint(tmp_path)
    assert checkpoint.name == f"step_{CHECKPOINT:012d}"
    saved = load_part(checkpoint, "agent", "cpu")
    saved_log_lam = saved["nets"]["log_lambda"]
    assert abs(saved_log_lam.item() - math.log(cfg.agent["dual_lam_init"])) > 1e-3  # λ moved before the save
    assert saved["optimizers"]["dual"]["state"], "the dual optimizer's Adam state is in the checkpoint"

    resumed = Trainer(cfg, tmp_path, TeCHAgent)
    assert resumed.restore(tmp_path) is True
    assert torch.equal(resumed.agent.nets.log_lambda.detach(), saved_log_lam)
    assert resumed.agent.rl_started == saved["rl_started"]
    resumed.run()
    assert comparable(read_metrics(tmp_path / "metrics.csv")) == comparable(straight["rows"])


def test_state_dict_round_trip_into_a_fresh_agent(straight):
    trained = straight["trainer"].agent
    fresh = TeCHAgent(TeCHAgent.Config.from_data(straight["cfg"].agent), straight["trainer"].ctx)
    fresh.load_state_dict(trained.state_dict())
    assert torch.equal(fresh.nets.log_lambda, trained.nets.log_lambda)
    assert fresh.rl_started is True
    assert fresh.optimizers.optimizers["dual"].state_dict()["state"][0]["step"] == \
        trained.optimizers.optimizers["dual"].state_dict()["state"][0]["step"]
    assert fresh.z_buffer.size == trained.z_buffer.size
    goals = straight["trainer"].expert.windows(3, 1)
    goals = {k: v[:, 0] for k, v in goals.items()}
    torch.testing.assert_close(fresh.infer_goal(goals), trained.infer_goal(goals))


def test_inference_tasks(straight):
    agent, expert = straight["trainer"].agent, straight["trainer"].expert
    d = agent.cfg.z_dim
    with pytest.raises(UnsupportedTaskError, match="reward prompting is FB's") as err:
        agent.infer_reward({}, torch.zeros(3))
    assert isinstance(err.value, UfoError) and isinstance(err.value, NotImplementedError)

    motion = {k: v[0] for k, v in expert.windows(1, 20).items()}  # 20 frames of one clip
    goal = agent.infer_goal(motion)
    assert goal.shape == (20, d)
    torch.testing.assert_close(goal.norm(dim=-1), torch.full((20,), math.sqrt(d)))
    tracking = agent.infer_tracking(motion)
    w = tracking_weights(agent.cfg.tracking_horizon, agent.cfg.tracking_discount)
    expected = torch.stack([sum(w[k] * goal[min(t + k, 19)] for k in range(len(w))) for t in range(20)])
    torch.testing.assert_close(tracking, project_z(expected))


def test_pretraining_threshold_above_the_buffer_capacity_is_an_error(straight):
    cfg = TeCHAgent.Config.from_data({**straight["cfg"].agent, "te_pretrain_env_steps": 10**6})
    agent = TeCHAgent(cfg, straight["trainer"].ctx)
    with pytest.raises(ValueError, match="never end"):
        agent.update(straight["trainer"].replay)


def test_free_geometry_with_future_pseudo_goals(tmp_path: Path):
    cfg = small_config(768, "agent.latent_geometry=free", "agent.pseudo_goals=future", "agent.future_mean=4.0",
                       "agent.te_pretrain_env_steps=512", "train.checkpoint_every=768")
    trainer = Trainer(cfg, tmp_path, TeCHAgent)
    rows = trainer.run()
    assert all(math.isfinite(v) for r in rows for v in r.values())
    assert rows[-1]["train/te_only"] == 0.0 and "train/actor_loss" in rows[-1]
    motion = {k: v[0] for k, v in trainer.expert.windows(1, 5).items()}
    norms = trainer.agent.infer_goal(motion).norm(dim=-1)
    assert not torch.allclose(norms, torch.full_like(norms, math.sqrt(cfg.agent["z_dim"])))  # not projected
