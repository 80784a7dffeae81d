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
from ufo_core.train.latent import RolloutLatents, ZBuffer, mix_latents, relabel, window_latents
from ufo_core.train.replay import ReplayBuffer
from ufo_fb.config import PRESETS, FBConfig
from ufo_fb.losses import fb_measure_loss, orthonormality_loss

Obs = Mapping[str, Tensor]


def _cat(obs: Obs, keys: list[str]) -> Tensor:
    return torch.cat([obs[k] for k in keys], dim=-1)


class FBNetworks(nn.Module):
    """Every network of the agent, with target copies, in one module (one state dict, one export source)."""

    def __init__(self, cfg: FBConfig, obs_dims: dict[str, int], action_dim: int, *, cpr: bool, aux: bool):
        super().__init__()
        width = lambda keys: sum(obs_dims[k] for k in keys)  # noqa: E731
        keys = {*cfg.forward.keys, *cfg.actor.keys, *cfg.backward.keys}
        if cpr:
            keys |= {*cfg.critic.keys, *cfg.discriminator.keys}
        if aux:
            keys |= set(cfg.aux_critic.keys)
        missing = sorted(keys - set(obs_dims))
        if missing:
            raise ValueError(f"FB networks read observation keys {missing}, which the environment does not provide "
                             f"(it has {sorted(obs_dims)}): fix the agent's *.keys settings")
        self.normalizer = ObsNormalizer({k: obs_dims[k] for k in sorted(keys)}, cfg.normalizer_momentum)

        def ensemble(c, out: int) -> ResidualEnsemble:
            return ResidualEnsemble(width(c.keys), cfg.z_dim, action_dim, out, hidden=c.hidden, depth=c.depth,
                                    embed_depth=c.embed_depth, ensemble=c.ensemble)

        self.forward_map = ensemble(cfg.forward, cfg.z_dim)
        self.backward_map = LatentEncoder(width(cfg.backward.keys), cfg.z_dim, hidden=cfg.backward.hidden,
                                          hidden_layers=cfg.backward.hidden_layers)
        self.actor = ResidualActor(width(cfg.actor.keys), cfg.z_dim, action_dim, hidden=cfg.actor.hidden,
                                   depth=cfg.actor.depth, embed_depth=cfg.actor.embed_depth)
        self.target_forward_map = _frozen_copy(self.forward_map)
        self.target_backward_map = _frozen_copy(self.backward_map)
        if cpr:
            self.discriminator = Discriminator(width(cfg.discriminator.keys), cfg.z_dim,
                                               hidden=cfg.discriminator.hidden,
                                               hidden_layers=cfg.discriminator.hidden_layers)
            self.critic = ensemble(cfg.critic, 1)
            self.target_critic = _frozen_copy(self.critic)
        if aux:
            self.aux_critic = ensemble(cfg.aux_critic, 1)
            self.target_aux_critic = _frozen_copy(self.aux_critic)
            self.aux_scaler = RewardScaler(cfg.aux_reward_tau)


def _frozen_copy(module: nn.Module) -> nn.Module:
    import copy

    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


class FBAgent:
    name: ClassVar[str] = "fb"
    Config: ClassVar[type[FBConfig]] = FBConfig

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
            unknown = sorted(set(cfg.aux_reward_scaling) - set(ctx.aux_names))
            if unknown:
                raise ValueError(f"agent.aux_reward_scaling names {unknown}, which the environment does not report "
                                 f"(it has {list(ctx.aux_names)})")
        self.nets = FBNetworks(cfg, ctx.obs_dims, ctx.action_dim, cpr=self.cpr, aux=self.aux).to(self.device)
        n = self.nets
        adam = torch.optim.Adam
        self.optimizers: dict[str, torch.optim.Optimizer] = {
            "forward": adam(n.forward_map.parameters(), lr=cfg.lr_f),
            "backward": adam(n.backward_map.parameters(), lr=cfg.lr_b),
            "actor": adam(n.actor.parameters(), lr=cfg.lr_actor)}
        if self.cpr:
            self.optimizers["discriminator"] = adam(n.discriminator.parameters(), lr=cfg.lr_discriminator)
            self.optimizers["critic"] = adam(n.critic.parameters(), lr=cfg.lr_critic)
        if self.aux:
            self.optimizers["aux_critic"] = adam(n.aux_critic.parameters(), lr=cfg.lr_aux_critic)
        self.generator = torch.Generator(device=self.device).manual_seed(ctx.seed + 10)
        self.z_buffer = ZBuffer(cfg.z_buffer_size, cfg.z_dim, self.device)
        self.obs_keys = sorted(n.normalizer.norms.keys())
        self.rollout = RolloutLatents(cfg.z_dim, update_every=cfg.update_z_every_step,
                                      use_buffer=cfg.use_mix_rollout, expert_length=cfg.rollout_expert_length,
                                      expert_fraction=cfg.rollout_expert_fraction, device=self.device)

    # ------------------------------------------------------------------ acting
    def act(self, obs: Obs, z: Tensor, *, deterministic: bool = True) -> Tensor:
        with torch.no_grad():
            mean = self.nets.actor(_cat(self.nets.normalizer(obs), self.cfg.actor.keys), z)
            return mean if deterministic else sample_action(mean, self.cfg.actor_std, None, self.generator)

    def rollout_latents(self, obs: Obs, episode_step: Tensor) -> Tensor:
        expert = self._expert_tracking_latents if self.cfg.rollout_expert_trajectories else None
        return self.rollout(episode_step, z_buffer=self.z_buffer, generator=self.generator, expert_latents=expert)

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """(k, L, d): at each step t of k expert windows, project(mean of B over the next seq_length frames)."""
        cfg = self.cfg
        frames = self.ctx.expert.windows(k, cfg.rollout_expert_length + cfg.seq_length)
        with torch.no_grad():
            b = self.nets.backward_map(_cat(self.nets.normalizer(frames), cfg.backward.keys))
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
                expert_z = window_latents(n.backward_map(_cat(expert_next, cfg.backward.keys)), cfg.seq_length)
        if self.cpr:
            loss, m = discriminator_loss(n.discriminator, _cat(expert_obs, cfg.discriminator.keys), expert_z,
                                         _cat(obs, cfg.discriminator.keys), rollout_z, gp_coef=cfg.grad_penalty,
                                         generator=g)
            self._step(["discriminator"], loss)
            metrics |= m

        with torch.no_grad():
            goal = n.backward_map(_cat(next_obs, cfg.backward.keys))
            mixed = mix_latents(goal, expert_z if expert_z is not None else goal, goal_ratio=cfg.train_goal_ratio,
                                expert_ratio=cfg.expert_asm_ratio, generator=g)
            self.z_buffer.add(mixed)
            z = relabel(rollout_z, mixed, cfg.relabel_ratio, generator=g)

        metrics |= self._update_fb(obs, action, next_obs, z, discount)
        with torch.no_grad():
            next_action = sample_action(n.actor(_cat(next_obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        if self.cpr:
            with torch.no_grad():
                reward = n.discriminator.reward(_cat(obs, cfg.discriminator.keys), z)[:, 0]
            loss, q = critic_td_loss(n.critic, n.target_critic, obs=_cat(obs, cfg.critic.keys), action=action, z=z,
                                     next_obs=_cat(next_obs, cfg.critic.keys), next_action=next_action,
                                     reward=reward, discount=discount, pessimism=cfg.critic_pessimism)
            self._step(["critic"], loss)
            metrics |= {"critic_loss": loss.detach(), "critic_q": q, "disc_reward": reward.mean()}
        if self.aux:
            aux = {k[4:]: v for k, v in batch.items() if k.startswith("aux/")}
            reward = n.aux_scaler(weighted_aux_reward(aux, cfg.aux_reward_scaling))
            loss, q = critic_td_loss(n.aux_critic, n.target_aux_critic, obs=_cat(obs, cfg.aux_critic.keys),
                                     action=action, z=z, next_obs=_cat(next_obs, cfg.aux_critic.keys),
                                     next_action=next_action, reward=reward, discount=discount,
                                     pessimism=cfg.aux_critic_pessimism)
            self._step(["aux_critic"], loss)
            metrics |= {"aux_critic_loss": loss.detach(), "aux_critic_q": q, "aux_reward": reward.mean()}
        metrics |= self._update_actor(obs, z)

        soft_update(n.target_forward_map, n.forward_map, cfg.fb_target_tau)
        soft_update(n.target_backward_map, n.backward_map, cfg.fb_target_tau)
        if self.cpr:
            soft_update(n.target_critic, n.critic, cfg.critic_target_tau)
        if self.aux:
            soft_update(n.target_aux_critic, n.aux_critic, cfg.critic_target_tau)
        return metrics

    def _update_fb(self, obs, action, next_obs, z, discount) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        fkeys, bkeys = cfg.forward.keys, cfg.backward.keys
        with torch.no_grad():
            next_action = sample_action(n.actor(_cat(next_obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
            target_f = n.target_forward_map(_cat(next_obs, fkeys), z, next_action)  # (k, N, d)
            target_b = n.target_backward_map(_cat(next_obs, bkeys))  # (N, d)
            target_m = pessimistic(target_f @ target_b.T, cfg.fb_pessimism)  # (N, N)
        f = n.forward_map(_cat(obs, fkeys), z, action)
        b = n.backward_map(_cat(next_obs, bkeys))
        fb_loss, off, diag = fb_measure_loss(f @ b.T, target_m, discount)
        ortho = orthonormality_loss(b)
        self._step(["forward", "backward"], fb_loss + cfg.ortho_coef * ortho)
        return {"fb_loss": fb_loss.detach(), "fb_offdiag": off, "fb_diag": diag, "ortho_loss": ortho.detach(),
                "b_norm": b.detach().norm(dim=-1).mean()}

    def _update_actor(self, obs, z) -> dict[str, Tensor]:
        cfg, n, g = self.cfg, self.nets, self.generator
        action = sample_action(n.actor(_cat(obs, cfg.actor.keys), z), cfg.actor_std, cfg.stddev_clip, g)
        f = n.forward_map(_cat(obs, cfg.forward.keys), z, action)
        q_fb = pessimistic((f * z).sum(-1), cfg.actor_pessimism)
        loss = -q_fb.mean()
        scale = q_fb.abs().mean().detach() if cfg.scale_reg else 1.0
        metrics = {"q_fb": q_fb.mean().detach()}
        if self.cpr:
            q_d = pessimistic(n.critic(_cat(obs, cfg.critic.keys), z, action)[..., 0], cfg.actor_pessimism)
            loss = loss - cfg.reg_coeff * scale * q_d.mean()
            metrics["q_disc"] = q_d.mean().detach()
        if self.aux:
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
        """Latents for a task. "goal": data = observations of goal states → one z per row. "tracking":
        data = observations of a motion (T frames) → z_t = project(mean B over frames t+1..t+seq) per step
        (the training window, also for inference). "reward": data = (observations s', rewards r) → one
        z = project(Σ r_i B(s'_i))."""
        n = self.nets
        with torch.no_grad():
            if task == "goal":
                return n.backward_map(_cat(n.normalizer(data), self.cfg.backward.keys))
            if task == "tracking":
                b = n.backward_map(_cat(n.normalizer(data), self.cfg.backward.keys))
                seq = self.cfg.seq_length
                padded = torch.cat([b[1:], b[-1:].expand(seq, -1)])  # the last frames repeat the final state
                return project_z(padded.unfold(0, seq, 1)[: b.shape[0]].mean(-1))
            if task == "reward":
                obs, reward = data
                total = torch.zeros(self.cfg.z_dim, device=self.device)
                size = self.cfg.inference_batch_size
                for i in range(0, reward.shape[0], size):
                    chunk = n.normalizer({k: v[i:i + size] for k, v in obs.items()})
                    total += (reward[i:i + size, None] * n.backward_map(_cat(chunk, self.cfg.backward.keys))).sum(0)
                return project_z(total)
        raise ValueError(f"unknown task '{task}' for the FB agent: choose goal, tracking or reward")

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(),
                "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
                "generator": self.generator.get_state(), "z_buffer": self.z_buffer.state_dict(),
                "rollout": self.rollout.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.generator.set_state(state["generator"].cpu())
        self.z_buffer.load_state_dict(state["z_buffer"])
        self.rollout.load_state_dict(state["rollout"])
