"""FB-CPR with an auxiliary critic (UFO-FB / BFM-Zero): forward-backward representations whose actor is
regularised towards expert motions (a z-conditioned discriminator and its critic) and towards safe
behaviour (a critic of weighted penalty terms).

One update, in the reference's order: discriminator → mixed latents and relabeling → F and B → CPR critic →
auxiliary critic → actor → target networks. CPR (`reg_coeff > 0`) and the auxiliary critic
(`reg_coeff_aux > 0`) can be switched off, which leaves plain FB.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ufo_core.nn import (
    AuxiliaryCritic,
    Critic,
    ObsNormalizer,
    Optimizers,
    build_actor,
    build_discriminator,
    build_encoder,
    build_ensemble,
    check_aux_scaling,
    check_keys,
    concat,
    discriminator_loss,
    frozen_copy,
    pessimistic,
    project_z,
    sample_action,
    soft_update,
)
from ufo_core.protocols import AgentContext
from ufo_core.train.latent import RolloutLatents, ZBuffer, mix_latents, relabel, window_latents
from ufo_core.train.replay import ReplayBuffer
from ufo_fb.config import PRESETS, FBConfig
from ufo_fb.losses import fb_measure_loss, orthonormality_loss

Obs = Mapping[str, Tensor]


class FBNetworks(nn.Module):
    """Every network of the agent, with target copies, in one module (one state dict, one export source)."""

    def __init__(self, cfg: FBConfig, obs_dims: dict[str, int], action_dim: int, *, cpr: bool, aux: bool):
        super().__init__()
        keys = [*cfg.forward.keys, *cfg.actor.keys, *cfg.backward.keys]
        keys += [*cfg.critic.keys, *cfg.discriminator.keys] if cpr else []
        keys += cfg.aux_critic.keys if aux else []
        self.normalizer = ObsNormalizer(check_keys("FB", keys, obs_dims), cfg.normalizer_momentum)
        self.forward_map = build_ensemble(cfg.forward, obs_dims, cfg.z_dim, action_dim, cfg.z_dim)
        self.backward_map = build_encoder(cfg.backward, obs_dims, cfg.z_dim)
        self.actor = build_actor(cfg.actor, obs_dims, cfg.z_dim, action_dim)
        self.target_forward_map = frozen_copy(self.forward_map)
        self.target_backward_map = frozen_copy(self.backward_map)
        if cpr:
            self.discriminator = build_discriminator(cfg.discriminator, obs_dims, cfg.z_dim)
            self.critic = Critic(cfg.critic, obs_dims, cfg.z_dim, action_dim)
        if aux:
            self.aux_critic = AuxiliaryCritic(cfg.aux_critic, obs_dims, cfg.z_dim, action_dim,
                                              scaling=cfg.aux_reward_scaling, reward_tau=cfg.aux_reward_tau)


class FBAgent:
    name: ClassVar[str] = "fb"
    Config: ClassVar[type[FBConfig]] = FBConfig
    #: what `ufo train` prints per row (the CSV has everything)
    headline_metrics: ClassVar[tuple[str, ...]] = ("fb_loss", "ortho_loss", "disc_loss", "critic_loss", "actor_loss")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return PRESETS

    def __init__(self, cfg: FBConfig, ctx: AgentContext):
        self.cfg, self.ctx, self.device = cfg, ctx, ctx.device
        self.cpr = cfg.reg_coeff > 0
        self.aux = cfg.reg_coeff_aux > 0
        needs_expert = self.cpr or cfg.expert_asm_ratio > 0 or cfg.rollout_expert_trajectories
        if needs_expert and ctx.expert is None:
            raise ValueError("FB with CPR, expert latents or expert rollouts needs motion data; set agent.reg_coeff=0, "
                             "agent.expert_asm_ratio=0 and agent.rollout_expert_trajectories=false for plain FB")
        if self.aux:
            check_aux_scaling(cfg.aux_reward_scaling, ctx.aux_names)
        self.nets = FBNetworks(cfg, ctx.obs_dims, ctx.action_dim, cpr=self.cpr, aux=self.aux).to(self.device)
        n = self.nets
        groups = {"forward": (n.forward_map.parameters(), cfg.lr_f),
                  "backward": (n.backward_map.parameters(), cfg.lr_b), "actor": (n.actor.parameters(), cfg.lr_actor)}
        if self.cpr:
            groups |= {"discriminator": (n.discriminator.parameters(), cfg.lr_discriminator),
                       "critic": (n.critic.online.parameters(), cfg.lr_critic)}
        if self.aux:
            groups["aux_critic"] = (n.aux_critic.online.parameters(), cfg.lr_aux_critic)
        self.optimizers = Optimizers(groups, clip_grad_norm=cfg.clip_grad_norm)
        self.generator = torch.Generator(device=self.device).manual_seed(ctx.seed + 10)
        self.z_buffer = ZBuffer(cfg.z_buffer_size, cfg.z_dim, self.device)
        self.obs_keys = sorted(n.normalizer.norms.keys())
        self.rollout = RolloutLatents(cfg.z_dim, update_every=cfg.update_z_every_step,
                                      use_buffer=cfg.use_mix_rollout, expert_length=cfg.rollout_expert_length,
                                      expert_fraction=cfg.rollout_expert_fraction, device=self.device)

    # ------------------------------------------------------------------ acting
    def act(self, obs: Obs, z: Tensor, *, deterministic: bool = True) -> Tensor:
        with torch.no_grad():
            mean = self.nets.actor(concat(self.nets.normalizer(obs), self.cfg.actor.keys), z)
            return mean if deterministic else sample_action(mean, self.cfg.actor_std, None, self.generator)

    def rollout_latents(self, obs: Obs, episode_step: Tensor) -> Tensor:
        expert = self._expert_tracking_latents if self.cfg.rollout_expert_trajectories else None
        return self.rollout(episode_step, z_buffer=self.z_buffer, generator=self.generator, expert_latents=expert)

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """(k, L, d): at each step t of k expert windows, project(mean of B over the next seq_length frames)."""
        cfg = self.cfg
        frames = self.ctx.expert.windows(k, cfg.rollout_expert_length + cfg.seq_length)
        with torch.no_grad():
            b = self.nets.backward_map(concat(self.nets.normalizer(frames), cfg.backward.keys))
        # window τ = t+1 .. t+seq (next states of steps t .. t+seq−1)
        windows = b[:, 1:].unfold(1, cfg.seq_length, 1)[:, :cfg.rollout_expert_length]  # (k, L, d, seq)
        return project_z(windows.mean(-1))

    # ------------------------------------------------------------------ learning
    def update(self, replay: ReplayBuffer) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        batch = replay.sample(cfg.batch_size, generator=g, next_keys=tuple(f"obs/{k}" for k in self.obs_keys))
        obs = {k: batch[f"obs/{k}"] for k in self.obs_keys}
        next_obs = {k: batch[f"next/obs/{k}"] for k in self.obs_keys}
        n.normalizer.update(obs)
        n.normalizer.update(next_obs)
        obs, next_obs = n.normalizer(obs), n.normalizer(next_obs)
        action, rollout_z = batch["action"], batch["z"]
        discount = cfg.discount * (1.0 - batch["terminated"].float())
        metrics: dict[str, Tensor] = {}

        expert_obs = expert_z = None
        if self.cpr or cfg.expert_asm_ratio > 0:
            raw_obs, raw_next = self.ctx.expert.transitions(cfg.batch_size // cfg.seq_length, cfg.seq_length,
                                                            self.obs_keys)
            expert_obs, expert_next = n.normalizer(raw_obs), n.normalizer(raw_next)
            with torch.no_grad():
                expert_z = window_latents(n.backward_map(concat(expert_next, cfg.backward.keys)), cfg.seq_length)
        if self.cpr:
            loss, m = discriminator_loss(n.discriminator, concat(expert_obs, cfg.discriminator.keys), expert_z,
                                         concat(obs, cfg.discriminator.keys), rollout_z, gp_coef=cfg.grad_penalty,
                                         generator=g)
            self.optimizers.step(["discriminator"], loss)
            metrics |= m

        with torch.no_grad():
            goal = n.backward_map(concat(next_obs, cfg.backward.keys))
            mixed = mix_latents(goal, expert_z if expert_z is not None else goal, goal_ratio=cfg.train_goal_ratio,
                                expert_ratio=cfg.expert_asm_ratio, generator=g)
            self.z_buffer.add(mixed)
            z = relabel(rollout_z, mixed, cfg.relabel_ratio, generator=g)

        metrics |= self._update_fb(obs, action, next_obs, z, discount)
        with torch.no_grad():
            next_action = sample_action(n.actor(concat(next_obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        if self.cpr:
            with torch.no_grad():
                reward = n.discriminator.reward(concat(obs, cfg.discriminator.keys), z)[:, 0]
            loss, q = n.critic.loss(obs=obs, action=action, z=z, next_obs=next_obs, next_action=next_action,
                                    reward=reward, discount=discount, pessimism=cfg.critic_pessimism)
            self.optimizers.step(["critic"], loss)
            metrics |= {"critic_loss": loss.detach(), "critic_q": q, "disc_reward": reward.mean()}
        if self.aux:
            reward = n.aux_critic.reward(batch)
            loss, q = n.aux_critic.loss(obs=obs, action=action, z=z, next_obs=next_obs, next_action=next_action,
                                        reward=reward, discount=discount, pessimism=cfg.aux_critic_pessimism)
            self.optimizers.step(["aux_critic"], loss)
            metrics |= {"aux_critic_loss": loss.detach(), "aux_critic_q": q, "aux_reward": reward.mean()}
        metrics |= self._update_actor(obs, z)

        soft_update(n.target_forward_map, n.forward_map, cfg.fb_target_tau)
        soft_update(n.target_backward_map, n.backward_map, cfg.fb_target_tau)
        if self.cpr:
            n.critic.update_target(cfg.critic_target_tau)
        if self.aux:
            n.aux_critic.update_target(cfg.critic_target_tau)
        return metrics

    def _update_fb(self, obs, action, next_obs, z, discount) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        fkeys, bkeys = cfg.forward.keys, cfg.backward.keys
        with torch.no_grad():
            next_action = sample_action(n.actor(concat(next_obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
            target_f = n.target_forward_map(concat(next_obs, fkeys), z, next_action)  # (k, N, d)
            target_b = n.target_backward_map(concat(next_obs, bkeys))  # (N, d)
            target_m = pessimistic(target_f @ target_b.T, cfg.fb_pessimism)  # (N, N)
        f = n.forward_map(concat(obs, fkeys), z, action)
        b = n.backward_map(concat(next_obs, bkeys))
        fb_loss, off, diag = fb_measure_loss(f @ b.T, target_m, discount)
        ortho = orthonormality_loss(b)
        self.optimizers.step(["forward", "backward"], fb_loss + cfg.ortho_coef * ortho)
        return {"fb_loss": fb_loss.detach(), "fb_offdiag": off, "fb_diag": diag, "ortho_loss": ortho.detach(),
                "b_norm": b.detach().norm(dim=-1).mean()}

    def _update_actor(self, obs, z) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        action = sample_action(n.actor(concat(obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        f = n.forward_map(concat(obs, cfg.forward.keys), z, action)
        q_fb = pessimistic((f * z).sum(-1), cfg.actor_pessimism)
        loss = -q_fb.mean()
        scale = q_fb.abs().mean().detach() if cfg.scale_reg else 1.0
        metrics = {"q_fb": q_fb.mean().detach()}
        if self.cpr:
            q_d = n.critic.value(obs, z, action, cfg.actor_pessimism)
            loss = loss - cfg.reg_coeff * scale * q_d.mean()
            metrics["q_disc"] = q_d.mean().detach()
        if self.aux:
            q_aux = n.aux_critic.value(obs, z, action, cfg.actor_pessimism)
            loss = loss - cfg.reg_coeff_aux * scale * q_aux.mean()
            metrics["q_aux"] = q_aux.mean().detach()
        self.optimizers.step(["actor"], loss)
        return metrics | {"actor_loss": loss.detach()}

    # ------------------------------------------------------------------ inference
    def infer_z(self, task: str, data: Any) -> Tensor:
        """Latents for a task. "goal": data = observations of goal states → one z per row. "tracking":
        data = observations of a motion (T frames) → z_t = project(mean B over frames t+1..t+seq) per step
        (the training window, also for inference). "reward": data = (observations s', rewards r) → one
        z = project(Σ r_i B(s'_i))."""
        n = self.nets
        with torch.no_grad():
            if task == "goal":
                return n.backward_map(concat(n.normalizer(data), self.cfg.backward.keys))
            if task == "tracking":
                b = n.backward_map(concat(n.normalizer(data), self.cfg.backward.keys))
                seq = self.cfg.seq_length
                padded = torch.cat([b[1:], b[-1:].expand(seq, -1)])  # the last frames repeat the final state
                return project_z(padded.unfold(0, seq, 1)[: b.shape[0]].mean(-1))
            if task == "reward":
                obs, reward = data
                total = torch.zeros(self.cfg.z_dim, device=self.device)
                size = self.cfg.inference_batch_size
                for i in range(0, reward.shape[0], size):
                    chunk = n.normalizer({k: v[i:i + size] for k, v in obs.items()})
                    total += (reward[i:i + size, None] * n.backward_map(concat(chunk, self.cfg.backward.keys))).sum(0)
                return project_z(total)
        raise ValueError(f"unknown task '{task}' for the FB agent: choose goal, tracking or reward")

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(),
                "optimizers": self.optimizers.state_dict(),
                "generator": self.generator.get_state(), "z_buffer": self.z_buffer.state_dict(),
                "rollout": self.rollout.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        self.optimizers.load_state_dict(state["optimizers"])
        self.generator.set_state(state["generator"].cpu())
        self.z_buffer.load_state_dict(state["z_buffer"])
        self.rollout.load_state_dict(state["rollout"])
