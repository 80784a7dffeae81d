"""TeCH (the reference's `tldr_dist_aux`): a goal encoder φ trained so that latent distance follows temporal
distance (TLDR's constrained objective with a learned dual variable λ), and a z-conditioned actor trained on
the goal-progress reward ||z − φ(s)|| − ||z − φ(s')|| plus a style reward from a z-conditioned discriminator,
regularised by an auxiliary critic of safety penalties.

One update, in the reference's order: while the replay buffer holds fewer than `te_pretrain_env_steps`
transitions, only φ and λ learn (TE-only pretraining). Afterwards: TE + dual step → expert latents (windows of
φ) → mixed latents and relabeling → discriminator reward (before its step) and progress reward → discriminator
→ critic → auxiliary critic → actor → critic and auxiliary-critic targets. What differs from the reference and
why is in `ufo_tech.config`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ufo_core.errors import UfoError
from ufo_core.nn import (
    Discriminator,
    LatentEncoder,
    ObsNormalizer,
    ResidualActor,
    ResidualEnsemble,
    RewardScaler,
    critic_td_loss,
    discriminator_loss,
    pessimistic,
    project_z,
    sample_action,
    soft_update,
    weighted_aux_reward,
)
from ufo_core.protocols import AgentContext
from ufo_core.train.latent import RolloutLatents, ZBuffer, mix_latents, relabel
from ufo_core.train.replay import ReplayBuffer
from ufo_tech.config import PRESETS, TeCHConfig
from ufo_tech.losses import discounted_window, dual_loss, progress_reward, te_objective, tracking_weights

Obs = Mapping[str, Tensor]


class UnsupportedTaskError(UfoError, NotImplementedError):
    """A task this agent has no latent for (TeCH: reward prompting)."""


def _cat(obs: Obs, keys: list[str]) -> Tensor:
    return torch.cat([obs[k] for k in keys], dim=-1)


def _frozen_copy(module: nn.Module) -> nn.Module:
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class TeCHNetworks(nn.Module):
    """Every network of the agent, with target copies, the normalizer, the aux reward scaler and log λ, in one
    module (one state dict, one export source)."""

    def __init__(self, cfg: TeCHConfig, obs_dims: dict[str, int], action_dim: int, *, disc: bool, aux: bool):
        super().__init__()
        width = lambda keys: sum(obs_dims[k] for k in keys)  # noqa: E731
        keys = {*cfg.goal_encoder.keys, *cfg.actor.keys, *cfg.critic.keys}
        if disc:
            keys |= set(cfg.discriminator.keys)
        if aux:
            keys |= set(cfg.aux_critic.keys)
        missing = sorted(keys - set(obs_dims))
        if missing:
            raise ValueError(f"TeCH networks read observation keys {missing}, which the environment does not "
                             f"provide (it has {sorted(obs_dims)}): fix the agent's *.keys settings")
        self.normalizer = ObsNormalizer({k: obs_dims[k] for k in sorted(keys)}, cfg.normalizer_momentum)

        def ensemble(c) -> ResidualEnsemble:
            return ResidualEnsemble(width(c.keys), cfg.z_dim, action_dim, 1, hidden=c.hidden, depth=c.depth,
                                    embed_depth=c.embed_depth, ensemble=c.ensemble)

        self.goal_encoder = LatentEncoder(width(cfg.goal_encoder.keys), cfg.z_dim, hidden=cfg.goal_encoder.hidden,
                                          hidden_layers=cfg.goal_encoder.hidden_layers,
                                          norm=cfg.latent_geometry == "sphere")
        self.log_lambda = nn.Parameter(torch.tensor(math.log(cfg.dual_lam_init)))
        self.actor = ResidualActor(width(cfg.actor.keys), cfg.z_dim, action_dim, hidden=cfg.actor.hidden,
                                   depth=cfg.actor.depth, embed_depth=cfg.actor.embed_depth)
        self.critic = ensemble(cfg.critic)
        self.target_critic = _frozen_copy(self.critic)
        if disc:
            self.discriminator = Discriminator(width(cfg.discriminator.keys), cfg.z_dim,
                                               hidden=cfg.discriminator.hidden,
                                               hidden_layers=cfg.discriminator.hidden_layers)
        if aux:
            self.aux_critic = ensemble(cfg.aux_critic)
            self.target_aux_critic = _frozen_copy(self.aux_critic)
            self.aux_scaler = RewardScaler(cfg.aux_reward_tau)


class TeCHAgent:
    name: ClassVar[str] = "tech"
    Config: ClassVar[type[TeCHConfig]] = TeCHConfig

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return PRESETS

    def __init__(self, cfg: TeCHConfig, ctx: AgentContext):
        self.cfg, self.ctx, self.device = cfg, ctx, ctx.device
        self.disc = cfg.disc_reward_coef > 0
        self.aux = cfg.reg_coeff_aux > 0
        needs_expert = self.disc or cfg.expert_asm_ratio > 0 or cfg.rollout_expert_trajectories
        if needs_expert and ctx.expert is None:
            raise ValueError("TeCH with the discriminator, expert latents or expert rollouts needs motion data; set "
                             "agent.disc_reward_coef=0, agent.expert_asm_ratio=0 and "
                             "agent.rollout_expert_trajectories=false to train without it")
        if self.aux:
            unknown = sorted(set(cfg.aux_reward_scaling) - set(ctx.aux_names))
            if unknown:
                raise ValueError(f"agent.aux_reward_scaling names {unknown}, which the environment does not report "
                                 f"(it has {list(ctx.aux_names)})")
        self.nets = TeCHNetworks(cfg, ctx.obs_dims, ctx.action_dim, disc=self.disc, aux=self.aux).to(self.device)
        n = self.nets
        adam = torch.optim.Adam
        self.optimizers: dict[str, torch.optim.Optimizer] = {
            "goal_encoder": adam(n.goal_encoder.parameters(), lr=cfg.lr_goal_encoder),
            "dual": adam([n.log_lambda], lr=cfg.lr_dual),
            "actor": adam(n.actor.parameters(), lr=cfg.lr_actor),
            "critic": adam(n.critic.parameters(), lr=cfg.lr_critic)}
        if self.disc:
            self.optimizers["discriminator"] = adam(n.discriminator.parameters(), lr=cfg.lr_discriminator)
        if self.aux:
            self.optimizers["aux_critic"] = adam(n.aux_critic.parameters(), lr=cfg.lr_aux_critic)
        self.generator = torch.Generator(device=self.device).manual_seed(ctx.seed + 10)
        self.z_buffer = ZBuffer(cfg.z_buffer_size, cfg.z_dim, self.device)
        self.obs_keys = sorted(n.normalizer.norms.keys())
        self.phi_keys = cfg.goal_encoder.keys
        self.weights = tracking_weights(cfg.tracking_horizon, cfg.tracking_discount, device=self.device)
        self.rollout = RolloutLatents(cfg.z_dim, update_every=cfg.update_z_every_step,
                                      use_buffer=cfg.use_mix_rollout, expert_length=cfg.rollout_expert_length,
                                      expert_fraction=cfg.rollout_expert_fraction, device=self.device)
        self.rl_started = False  # latched once len(replay) reaches te_pretrain_env_steps (checkpointed)
        self._phase = {False: torch.ones((), device=self.device), True: torch.zeros((), device=self.device)}

    # ------------------------------------------------------------------ latents
    def _project(self, z: Tensor) -> Tensor:
        return project_z(z) if self.cfg.latent_geometry == "sphere" else z

    def _phi(self, normalized: Obs) -> Tensor:
        """φ of normalised observations (projected in the sphere geometry by the encoder itself)."""
        return self.nets.goal_encoder(_cat(normalized, self.phi_keys))

    def _tracking(self, phi: Tensor) -> Tensor:
        """Tracking latents of φ sequences (..., T, d): the discounted look-ahead window, projected if sphere."""
        return self._project(discounted_window(phi, self.weights))

    def _expert_latents(self, expert_next: Obs) -> Tensor:
        """(W·seq, d) window-major expert next states → project(mean φ over each window), repeated per step."""
        seq = self.cfg.seq_length
        phi = self._phi(expert_next)
        z = self._project(phi.view(-1, seq, phi.shape[-1]).mean(1))
        return z.repeat_interleave(seq, dim=0)

    # ------------------------------------------------------------------ acting
    def act(self, obs: Obs, z: Tensor, *, deterministic: bool = True) -> Tensor:
        with torch.no_grad():
            mean = self.nets.actor(_cat(self.nets.normalizer(obs), self.cfg.actor.keys), z)
            return mean if deterministic else sample_action(mean, self.cfg.actor_std, None, self.generator)

    def rollout_latents(self, obs: Obs, episode_step: Tensor) -> Tensor:
        expert = self._expert_tracking_latents if self.cfg.rollout_expert_trajectories else None
        return self.rollout(episode_step, z_buffer=self.z_buffer, generator=self.generator, expert_latents=expert)

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """(k, L, d): the tracking latents (as `infer_z("tracking")`) of k expert windows of L steps."""
        cfg = self.cfg
        frames = self.ctx.expert.windows(k, cfg.rollout_expert_length + cfg.tracking_horizon)
        with torch.no_grad():
            phi = self._phi(self.nets.normalizer(frames))
            return self._tracking(phi)[:, :cfg.rollout_expert_length]

    # ------------------------------------------------------------------ learning
    def update(self, replay: ReplayBuffer) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        if not self.rl_started:
            if cfg.te_pretrain_env_steps > replay.capacity:
                raise ValueError(f"agent.te_pretrain_env_steps ({cfg.te_pretrain_env_steps:,}) exceeds the replay "
                                 f"capacity ({replay.capacity:,} transitions): pretraining would never end")
            self.rl_started = len(replay) >= cfg.te_pretrain_env_steps
        future = cfg.pseudo_goals == "future"
        batch = replay.sample(cfg.batch_size, generator=g, next_keys=tuple(f"obs/{k}" for k in self.obs_keys),
                              future_keys=tuple(f"obs/{k}" for k in self.phi_keys) if future else (),
                              future_mean=cfg.future_mean)
        obs = {k: batch[f"obs/{k}"] for k in self.obs_keys}
        next_obs = {k: batch[f"next/obs/{k}"] for k in self.obs_keys}
        n.normalizer.update(obs)  # rollout observations only: expert frames would bias the statistics
        n.normalizer.update(next_obs)
        obs, next_obs = n.normalizer(obs), n.normalizer(next_obs)
        goals = n.normalizer({k: batch[f"future/obs/{k}"] for k in self.phi_keys}) if future else None

        metrics: dict[str, Tensor] = {"te_only": self._phase[self.rl_started]}  # 1 while TE-only
        if not self.rl_started or cfg.te_during_rl:
            metrics |= self._update_te(obs, next_obs, goals)
        if not self.rl_started:
            return metrics

        action, rollout_z = batch["action"], batch["z"]
        discount = cfg.discount * (1.0 - batch["terminated"].float())
        expert_obs = expert_z = None
        with torch.no_grad():
            if self.disc or cfg.expert_asm_ratio > 0:
                raw_obs, raw_next = self.ctx.expert.transitions(cfg.batch_size // cfg.seq_length, cfg.seq_length,
                                                                self.obs_keys)
                expert_obs = n.normalizer(raw_obs)
                expert_z = self._expert_latents(n.normalizer(raw_next))
            phi_s, phi_next = self._phi(obs), self._phi(next_obs)
            mixed = mix_latents(phi_next, expert_z if expert_z is not None else phi_next,
                                goal_ratio=cfg.train_goal_ratio, expert_ratio=cfg.expert_asm_ratio, generator=g)
            self.z_buffer.add(mixed)
            z = relabel(rollout_z, mixed, cfg.relabel_ratio, generator=g)
            reward = cfg.progress_reward_scale * progress_reward(z, phi_s, phi_next)
            metrics["progress_reward"] = reward.mean()
            if self.disc:
                disc_reward = n.discriminator.reward(_cat(obs, cfg.discriminator.keys), z)[:, 0]
                reward = reward + cfg.disc_reward_coef * disc_reward
                metrics["disc_reward"] = disc_reward.mean()
        if self.disc:
            loss, m = discriminator_loss(n.discriminator, _cat(expert_obs, cfg.discriminator.keys), expert_z,
                                         _cat(obs, cfg.discriminator.keys), z, gp_coef=cfg.grad_penalty, generator=g)
            self._step(["discriminator"], loss)
            metrics |= m

        with torch.no_grad():
            next_action = sample_action(n.actor(_cat(next_obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        loss, q = critic_td_loss(n.critic, n.target_critic, obs=_cat(obs, cfg.critic.keys), action=action, z=z,
                                 next_obs=_cat(next_obs, cfg.critic.keys), next_action=next_action, reward=reward,
                                 discount=discount, pessimism=cfg.critic_pessimism)
        self._step(["critic"], loss)
        metrics |= {"critic_loss": loss.detach(), "critic_q": q, "reward": reward.mean()}
        if self.aux:
            aux = {k[4:]: v for k, v in batch.items() if k.startswith("aux/")}
            aux_reward = n.aux_scaler(weighted_aux_reward(aux, cfg.aux_reward_scaling))
            loss, q = critic_td_loss(n.aux_critic, n.target_aux_critic, obs=_cat(obs, cfg.aux_critic.keys),
                                     action=action, z=z, next_obs=_cat(next_obs, cfg.aux_critic.keys),
                                     next_action=next_action, reward=aux_reward, discount=discount,
                                     pessimism=cfg.aux_critic_pessimism)
            self._step(["aux_critic"], loss)
            metrics |= {"aux_critic_loss": loss.detach(), "aux_critic_q": q, "aux_reward": aux_reward.mean()}
        metrics |= self._update_actor(obs, z)

        soft_update(n.target_critic, n.critic, cfg.critic_target_tau)
        if self.aux:
            soft_update(n.target_aux_critic, n.aux_critic, cfg.critic_target_tau)
        return metrics

    def _update_te(self, obs: Obs, next_obs: Obs, goals: Obs | None) -> dict[str, Tensor]:
        """One step of φ on −J and (with `dual_reg`) one of log λ on the dual loss; pseudo-goals are `goals`
        (future states) or the next states rolled by one row (in-batch)."""
        cfg, n = self.cfg, self.nets
        phi_x, phi_y = self._phi(obs), self._phi(next_obs)
        phi_g = self._phi(goals) if goals is not None else torch.roll(phi_y, 1, dims=0)
        lam = n.log_lambda.exp()
        j, c, d = te_objective(phi_x, phi_y, phi_g, lam, scale=cfg.te_scale, beta=cfg.te_beta,
                               geometry=cfg.latent_geometry, slack=cfg.dual_slack)
        if cfg.dual_reg:
            self._step(["goal_encoder", "dual"], -j + dual_loss(n.log_lambda, c))
        else:
            self._step(["goal_encoder"], -j)
        step = (phi_y - phi_x).detach().norm(dim=-1)
        return {"te_loss": -j.detach(), "te_distance": d.detach().mean(), "te_slack": c.detach().mean(),
                "te_step": step.mean(), "dual_lambda": lam.detach(), "phi_norm": phi_x.detach().norm(dim=-1).mean()}

    def _update_actor(self, obs: Obs, z: Tensor) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        action = sample_action(n.actor(_cat(obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        q = pessimistic(n.critic(_cat(obs, cfg.critic.keys), z, action)[..., 0], cfg.actor_pessimism)
        loss = -q.mean()
        metrics = {"q": q.mean().detach()}
        if self.aux:
            scale = q.abs().mean().detach() if cfg.scale_reg else 1.0
            q_aux = pessimistic(n.aux_critic(_cat(obs, cfg.aux_critic.keys), z, action)[..., 0], cfg.actor_pessimism)
            loss = loss - cfg.reg_coeff_aux * scale * q_aux.mean()
            metrics["q_aux"] = q_aux.mean().detach()
        self._step(["actor"], loss)
        return metrics | {"actor_loss": loss.detach()}

    def _step(self, names: list[str], loss: Tensor) -> None:
        opts = [self.optimizers[k] for k in names]
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        for opt in opts:
            if self.cfg.clip_grad_norm > 0:
                params = [p for group in opt.param_groups for p in group["params"]]
                torch.nn.utils.clip_grad_norm_(params, self.cfg.clip_grad_norm)
            opt.step()

    # ------------------------------------------------------------------ inference
    def infer_z(self, task: str, data: Any) -> Tensor:
        """Latents for a task. "goal": data = observations of goal states → z = φ(s_g) per row. "tracking":
        data = observations of a motion (T frames) → z_t = Σ_{k=0}^{H} w_k φ(s_{t+k}), w_k ∝ γ_w^k, Σ w = 1
        (frames past the end repeat the last), projected in the sphere geometry. "reward" is not supported."""
        n = self.nets
        if task == "reward":
            raise UnsupportedTaskError(
                "reward prompting is FB's, not TeCH's: TeCH's latents are goals in φ-space, and it learns no "
                "successor measure to turn a reward into a latent. Use task 'goal' or 'tracking', or train the FB "
                "agent (--algo fb) for reward prompting.")
        with torch.no_grad():
            if task == "goal":
                return self._phi(n.normalizer(data))
            if task == "tracking":
                return self._tracking(self._phi(n.normalizer(data)))
        raise ValueError(f"unknown task '{task}' for the TeCH agent: choose goal or tracking")

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(),
                "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
                "generator": self.generator.get_state(), "z_buffer": self.z_buffer.state_dict(),
                "rollout": self.rollout.state_dict(), "rl_started": self.rl_started}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.generator.set_state(state["generator"].cpu())
        self.z_buffer.load_state_dict(state["z_buffer"])
        self.rollout.load_state_dict(state["rollout"])
        self.rl_started = bool(state["rl_started"])
