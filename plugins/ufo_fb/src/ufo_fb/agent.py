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
from torch.profiler import record_function

from ufo_core.agents.latent import mix_latents, relabel, window_latents
from ufo_core.agents.latent_agent import LatentActorCritic
from ufo_core.nn import (
    AuxiliaryCritic,
    Critic,
    LatentEncoder,
    ObsNormalizer,
    build_actor,
    build_discriminator,
    build_encoder,
    build_ensemble,
    check_keys,
    concat,
    discriminator_loss,
    frozen_copy,
    pessimistic,
    project_z,
    soft_update,
)
from ufo_core.protocols import AgentContext, Replay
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


class FBAgent(LatentActorCritic):
    name: ClassVar[str] = "fb"
    Config: ClassVar[type[FBConfig]] = FBConfig
    #: what `ufo train` prints per row (the CSV has everything)
    headline_metrics: ClassVar[tuple[str, ...]] = ("fb_loss", "ortho_loss", "disc_loss", "critic_loss", "actor_loss")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return PRESETS

    def __init__(self, cfg: FBConfig, ctx: AgentContext):
        self.cpr = cfg.reg_coeff > 0
        needs_expert = self.cpr or cfg.expert_asm_ratio > 0 or cfg.rollout_expert_trajectories
        super().__init__(cfg, ctx, needs_expert=needs_expert,
                         expert_off="agent.reg_coeff=0, agent.expert_asm_ratio=0 and "
                                    "agent.rollout_expert_trajectories=false (plain FB)")
        self.nets = FBNetworks(cfg, ctx.obs_dims, ctx.action_dim, cpr=self.cpr, aux=self.aux).to(self.device)
        n = self.nets
        groups = {"forward": (n.forward_map.parameters(), cfg.lr_f),
                  "backward": (n.backward_map.parameters(), cfg.lr_b), "actor": (n.actor.parameters(), cfg.lr_actor)}
        if self.cpr:
            groups |= {"discriminator": (n.discriminator.parameters(), cfg.lr_discriminator),
                       "critic": (n.critic.online.parameters(), cfg.lr_critic)}
        self._init_learning(groups)

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """At each step t of k expert windows, project(mean of B over the next seq_length frames)."""
        cfg = self.cfg
        frames = self.ctx.expert.windows(k, cfg.rollout_expert_length + cfg.seq_length)
        with torch.no_grad():
            b = self.nets.backward_map(concat(self.nets.normalizer(frames), cfg.backward.keys))
        # window τ = t+1 .. t+seq (next states of steps t .. t+seq−1)
        windows = b[:, 1:].unfold(1, cfg.seq_length, 1)[:, :cfg.rollout_expert_length]  # (k, L, d, seq)
        return project_z(windows.mean(-1))

    # ------------------------------------------------------------------ learning
    def _draw(self, replay: Replay) -> tuple[dict[str, Tensor], None]:
        inputs = self._draw_replay(replay)
        if self.cpr or self.cfg.expert_asm_ratio > 0:
            inputs |= self._draw_expert()
        return inputs, None

    def _learn(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        obs, next_obs = self._normalized(inputs)
        action, rollout_z = inputs["action"], inputs["z"]
        discount = cfg.discount * (1.0 - inputs["terminated"].float())
        metrics: dict[str, Tensor] = {}

        expert_obs = expert_z = None
        if self.cpr or cfg.expert_asm_ratio > 0:
            expert_obs, expert_next = self._expert_transitions(inputs)
            with torch.no_grad():
                expert_z = window_latents(n.backward_map(concat(expert_next, cfg.backward.keys)), cfg.seq_length)
        if self.cpr:
            loss, m = discriminator_loss(n.discriminator, concat(expert_obs, cfg.discriminator.keys), expert_z,
                                         concat(obs, cfg.discriminator.keys), rollout_z, gp_coef=cfg.grad_penalty,
                                         generator=g)
            self.optimizers.step(["discriminator"], loss)
            metrics |= m

        # B of the next states, once: detached, they are this update's goal latents; with their graph, the FB
        # loss's B (no step touches B in between, so the two would be the same forward)
        b = n.backward_map(concat(next_obs, cfg.backward.keys))
        with torch.no_grad():
            goal = b.detach()
            mixed = mix_latents(goal, expert_z if expert_z is not None else goal, goal_ratio=cfg.train_goal_ratio,
                                expert_ratio=cfg.expert_asm_ratio, generator=g)
            self._fresh_latents = mixed
            z = relabel(rollout_z, mixed, cfg.relabel_ratio, generator=g)

        # π's mean at the next states, once: the FB targets and the critics' TD targets both act there, with
        # the same actor weights (only F and B step in between)
        with torch.no_grad():
            next_mean = n.actor(concat(next_obs, cfg.actor.keys), z)
        metrics |= self._update_fb(obs, action, next_obs, b, z, discount, next_mean)
        if self.cpr or self.aux:
            with torch.no_grad():
                next_action = self._policy_action(next_obs, z, mean=next_mean)
            td = {"obs": obs, "action": action, "z": z, "next_obs": next_obs, "next_action": next_action,
                  "discount": discount}
            if self.cpr:
                with torch.no_grad():
                    reward = n.discriminator.reward(concat(obs, cfg.discriminator.keys), z)[:, 0]
                metrics |= self._td_step("critic", n.critic, reward, pessimism=cfg.critic_pessimism, **td)
                metrics["disc_reward"] = reward.mean()
            metrics |= self._aux_step(inputs, **td)
        metrics |= self._actor_step(obs, z)

        soft_update(n.target_forward_map, n.forward_map, cfg.fb_target_tau)
        soft_update(n.target_backward_map, n.backward_map, cfg.fb_target_tau)
        if self.cpr:
            n.critic.update_target(cfg.critic_target_tau)
        self._update_aux_target()
        return metrics

    def _update_fb(self, obs, action, next_obs, b, z, discount, next_mean) -> dict[str, Tensor]:
        """`b`: B(next_obs) with its graph; `next_mean`: π's mean at (next_obs, z)."""
        cfg, n = self.cfg, self.nets
        fkeys, bkeys = cfg.forward.keys, cfg.backward.keys
        with torch.no_grad(), record_function("ufo/fb_targets"):
            next_action = self._policy_action(next_obs, z, mean=next_mean)
            target_f = n.target_forward_map(concat(next_obs, fkeys), z, next_action)  # (k, N, d)
            target_b = n.target_backward_map(concat(next_obs, bkeys))  # (N, d)
            target_m = pessimistic(target_f @ target_b.T, cfg.fb_pessimism)  # (N, N)
        f = n.forward_map(concat(obs, fkeys), z, action)
        fb_loss, off, diag = fb_measure_loss(f @ b.T, target_m, discount)
        ortho = orthonormality_loss(b)
        self.optimizers.step(["forward", "backward"], fb_loss + cfg.ortho_coef * ortho)
        return {"fb_loss": fb_loss.detach(), "fb_offdiag": off, "fb_diag": diag, "ortho_loss": ortho.detach(),
                "b_norm": b.detach().norm(dim=-1).mean()}

    def _actor_value(self, obs, z, action) -> tuple[Tensor, dict[str, Tensor]]:
        q_fb = pessimistic((self.nets.forward_map(concat(obs, self.cfg.forward.keys), z, action) * z).sum(-1),
                           self.cfg.actor_pessimism)
        return q_fb, {"q_fb": q_fb.mean().detach()}

    def _actor_regularisers(self) -> list[tuple[str, float, Critic]]:
        return [("q_disc", self.cfg.reg_coeff, self.nets.critic)] if self.cpr else []

    # ------------------------------------------------------------------ inference
    def _latent_encoder(self) -> tuple[LatentEncoder, list[str]]:
        return self.nets.backward_map, self.cfg.backward.keys

    @torch.no_grad()
    def infer_goal(self, obs: Obs) -> Tensor:
        """z = B(s_g), one per goal state."""
        return self.nets.backward_map(concat(self.nets.normalizer(obs), self.cfg.backward.keys))

    @torch.no_grad()
    def infer_tracking(self, obs: Obs) -> Tensor:
        """z_t = project(mean B over frames t+1..t+seq) per step (the training window, also for inference)."""
        b = self.infer_goal(obs)
        seq = self.cfg.seq_length
        padded = torch.cat([b[1:], b[-1:].expand(seq, -1)])  # the last frames repeat the final state
        return project_z(padded.unfold(0, seq, 1)[: b.shape[0]].mean(-1))

    @torch.no_grad()
    def infer_reward(self, obs: Obs, rewards: Tensor) -> Tensor:
        """z = project(Σ r_i B(s'_i)) over the sampled states s' and their rewards r, in inference batches."""
        n = self.nets
        total = torch.zeros(self.cfg.z_dim, device=self.device)
        size = self.cfg.inference_batch_size
        for i in range(0, rewards.shape[0], size):
            chunk = n.normalizer({k: v[i:i + size] for k, v in obs.items()})
            total += (rewards[i:i + size, None] * n.backward_map(concat(chunk, self.cfg.backward.keys))).sum(0)
        return project_z(total)
