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

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ufo_core.agents.latent import mix_latents, relabel, window_latents
from ufo_core.agents.latent_agent import LatentActorCritic
from ufo_core.errors import UnsupportedTaskError
from ufo_core.nn import (
    AuxiliaryCritic,
    Critic,
    LatentEncoder,
    ObsNormalizer,
    build_actor,
    build_discriminator,
    build_encoder,
    check_keys,
    concat,
    discriminator_loss,
    project_z,
)
from ufo_core.protocols import AgentContext, Replay
from ufo_tech.config import PRESETS, TeCHConfig
from ufo_tech.losses import discounted_window, dual_loss, progress_reward, te_objective, tracking_weights

Obs = Mapping[str, Tensor]




class TeCHNetworks(nn.Module):
    """Every network of the agent, with target copies, the normalizer, the aux reward scaler and log λ, in one
    module (one state dict, one export source)."""

    def __init__(self, cfg: TeCHConfig, obs_dims: dict[str, int], action_dim: int, *, disc: bool, aux: bool):
        super().__init__()
        keys = [*cfg.goal_encoder.keys, *cfg.actor.keys, *cfg.critic.keys]
        keys += cfg.discriminator.keys if disc else []
        keys += cfg.aux_critic.keys if aux else []
        self.normalizer = ObsNormalizer(check_keys("TeCH", keys, obs_dims), cfg.normalizer_momentum)
        self.goal_encoder = build_encoder(cfg.goal_encoder, obs_dims, cfg.z_dim, norm=cfg.latent_geometry == "sphere")
        self.log_lambda = nn.Parameter(torch.tensor(math.log(cfg.dual_lam_init)))
        self.actor = build_actor(cfg.actor, obs_dims, cfg.z_dim, action_dim)
        self.critic = Critic(cfg.critic, obs_dims, cfg.z_dim, action_dim)
        if disc:
            self.discriminator = build_discriminator(cfg.discriminator, obs_dims, cfg.z_dim)
        if aux:
            self.aux_critic = AuxiliaryCritic(cfg.aux_critic, obs_dims, cfg.z_dim, action_dim,
                                              scaling=cfg.aux_reward_scaling, reward_tau=cfg.aux_reward_tau)


class TeCHAgent(LatentActorCritic):
    name: ClassVar[str] = "tech"
    Config: ClassVar[type[TeCHConfig]] = TeCHConfig
    #: what `ufo train` prints per row (the CSV has everything)
    headline_metrics: ClassVar[tuple[str, ...]] = ("te_loss", "dual_lambda", "critic_loss", "actor_loss")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return PRESETS

    @classmethod
    def warmup_phases(cls, cfg: TeCHConfig) -> dict[str, int]:
        """Only φ and λ learn until replay holds `te_pretrain_env_steps` transitions (`ufo train` warns of a run
        shorter than that)."""
        return {"TeCH's TE-only pretraining (agent.te_pretrain_env_steps; only φ and λ learn)":
                cfg.te_pretrain_env_steps}

    def __init__(self, cfg: TeCHConfig, ctx: AgentContext):
        self.disc = cfg.disc_reward_coef > 0
        needs_expert = self.disc or cfg.expert_asm_ratio > 0 or cfg.rollout_expert_trajectories
        super().__init__(cfg, ctx, needs_expert=needs_expert,
                         expert_off="agent.disc_reward_coef=0, agent.expert_asm_ratio=0 and "
                                    "agent.rollout_expert_trajectories=false")
        self.nets = TeCHNetworks(cfg, ctx.obs_dims, ctx.action_dim, disc=self.disc, aux=self.aux).to(self.device)
        n = self.nets
        groups = {"goal_encoder": (n.goal_encoder.parameters(), cfg.lr_goal_encoder),
                  "dual": ([n.log_lambda], cfg.lr_dual), "actor": (n.actor.parameters(), cfg.lr_actor),
                  "critic": (n.critic.online.parameters(), cfg.lr_critic)}
        if self.disc:
            groups["discriminator"] = (n.discriminator.parameters(), cfg.lr_discriminator)
        self._init_learning(groups)
        self.phi_keys = cfg.goal_encoder.keys
        self.weights = tracking_weights(cfg.tracking_horizon, cfg.tracking_discount, device=self.device)
        self.rl_started = False  # latched once len(replay) reaches te_pretrain_env_steps (checkpointed)
        self._phase = {False: torch.ones((), device=self.device), True: torch.zeros((), device=self.device)}

    # ------------------------------------------------------------------ latents
    def _project(self, z: Tensor) -> Tensor:
        return project_z(z) if self.cfg.latent_geometry == "sphere" else z

    def _phi(self, normalized: Obs) -> Tensor:
        """φ of normalised observations (projected in the sphere geometry by the encoder itself)."""
        return self.nets.goal_encoder(concat(normalized, self.phi_keys))

    def _tracking(self, phi: Tensor) -> Tensor:
        """Tracking latents of φ sequences (..., T, d): the discounted look-ahead window, projected if sphere."""
        return self._project(discounted_window(phi, self.weights))

    def _expert_latents(self, expert_next: Obs) -> Tensor:
        """(W·seq, d) window-major expert next states → project(mean φ over each window), repeated per step."""
        return window_latents(self._phi(expert_next), self.cfg.seq_length,
                              project=self.cfg.latent_geometry == "sphere")

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """The tracking latents (as `infer_tracking`) of k expert windows."""
        cfg = self.cfg
        frames = self.ctx.expert.windows(k, cfg.rollout_expert_length + cfg.tracking_horizon)
        with torch.no_grad():
            phi = self._phi(self.nets.normalizer(frames))
            return self._tracking(phi)[:, :cfg.rollout_expert_length]

    # ------------------------------------------------------------------ learning
    def _draw(self, replay: Replay) -> tuple[dict[str, Tensor], bool]:
        """The key is the phase: TE-only pretraining and RL are two different steps."""
        cfg = self.cfg
        if not self.rl_started:
            if cfg.te_pretrain_env_steps > replay.capacity:
                raise ValueError(f"agent.te_pretrain_env_steps ({cfg.te_pretrain_env_steps:,}) exceeds the replay "
                                 f"capacity ({replay.capacity:,} transitions): pretraining would never end")
            self.rl_started = len(replay) >= cfg.te_pretrain_env_steps
        inputs = self._draw_replay(replay, future_keys=self.phi_keys if cfg.pseudo_goals == "future" else (),
                                   future_mean=cfg.future_mean)
        if self.rl_started and (self.disc or cfg.expert_asm_ratio > 0):
            inputs |= self._draw_expert()
        return inputs, self.rl_started

    def _learn(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        obs, next_obs = self._normalized(inputs)
        future = cfg.pseudo_goals == "future"
        goals = n.normalizer({k: inputs[f"future/obs/{k}"] for k in self.phi_keys}) if future else None

        metrics: dict[str, Tensor] = {"te_only": self._phase[self.rl_started]}  # 1 while TE-only
        if not self.rl_started or cfg.te_during_rl:
            metrics |= self._update_te(obs, next_obs, goals)
        if not self.rl_started:
            self._fresh_latents = None
            return metrics

        action, rollout_z = inputs["action"], inputs["z"]
        discount = cfg.discount * (1.0 - inputs["terminated"].float())
        expert_obs = expert_z = None
        with torch.no_grad():
            if self.disc or cfg.expert_asm_ratio > 0:
                expert_obs, expert_next = self._expert_transitions(inputs)
                expert_z = self._expert_latents(expert_next)
            phi_s, phi_next = self._phi(obs), self._phi(next_obs)
            mixed = mix_latents(phi_next, expert_z if expert_z is not None else phi_next,
                                goal_ratio=cfg.train_goal_ratio, expert_ratio=cfg.expert_asm_ratio, generator=g)
            self._fresh_latents = mixed
            z = relabel(rollout_z, mixed, cfg.relabel_ratio, generator=g)
            reward = cfg.progress_reward_scale * progress_reward(z, phi_s, phi_next)
            metrics["progress_reward"] = reward.mean()
            if self.disc:
                disc_reward = n.discriminator.reward(concat(obs, cfg.discriminator.keys), z)[:, 0]
                reward = reward + cfg.disc_reward_coef * disc_reward
                metrics["disc_reward"] = disc_reward.mean()
        if self.disc:
            loss, m = discriminator_loss(n.discriminator, concat(expert_obs, cfg.discriminator.keys), expert_z,
                                         concat(obs, cfg.discriminator.keys), z, gp_coef=cfg.grad_penalty, generator=g)
            self.optimizers.step(["discriminator"], loss)
            metrics |= m

        with torch.no_grad():
            next_action = self._policy_action(next_obs, z)
        td = {"obs": obs, "action": action, "z": z, "next_obs": next_obs, "next_action": next_action,
              "discount": discount}
        metrics |= self._td_step("critic", n.critic, reward, pessimism=cfg.critic_pessimism, **td)
        metrics["reward"] = reward.mean()
        metrics |= self._aux_step(inputs, **td)
        metrics |= self._actor_step(obs, z)

        n.critic.update_target(cfg.critic_target_tau)
        self._update_aux_target()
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
            self.optimizers.step(["goal_encoder", "dual"], -j + dual_loss(n.log_lambda, c))
        else:
            self.optimizers.step(["goal_encoder"], -j)
        step = (phi_y - phi_x).detach().norm(dim=-1)
        return {"te_loss": -j.detach(), "te_distance": d.detach().mean(), "te_slack": c.detach().mean(),
                "te_step": step.mean(), "dual_lambda": lam.detach(), "phi_norm": phi_x.detach().norm(dim=-1).mean()}

    def _actor_value(self, obs: Obs, z: Tensor, action: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        q = self.nets.critic.value(obs, z, action, self.cfg.actor_pessimism)
        return q, {"q": q.mean().detach()}

    # ------------------------------------------------------------------ inference
    def _latent_encoder(self) -> tuple[LatentEncoder, list[str]]:
        return self.nets.goal_encoder, self.phi_keys

    @torch.no_grad()
    def infer_goal(self, obs: Obs) -> Tensor:
        """z = φ(s_g), one per goal state."""
        return self._phi(self.nets.normalizer(obs))

    @torch.no_grad()
    def infer_tracking(self, obs: Obs) -> Tensor:
        """z_t = Σ_{k=0}^{H} w_k φ(s_{t+k}), w_k ∝ γ_w^k, Σ w = 1 (frames past the end repeat the last), projected
        in the sphere geometry."""
        return self._tracking(self.infer_goal(obs))

    def infer_reward(self, obs: Obs, rewards: Tensor) -> Tensor:
        """Not TeCH's: it learns no successor measure to turn a reward into a latent."""
        raise UnsupportedTaskError(
            "reward prompting is FB's, not TeCH's: TeCH's latents are goals in φ-space, and it learns no "
            "successor measure to turn a reward into a latent. Use a goal or tracking prompt, or train the FB "
            "agent (--algo fb) for reward prompting.")

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return super().state_dict() | {"rl_started": self.rl_started}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.rl_started = bool(state["rl_started"])
