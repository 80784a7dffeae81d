"""What every latent-conditioned actor-critic agent of ufo does the same way, written once.

FB and TeCH differ in how they learn their latent space (F and B on the successor measure; φ on temporal
distance) and in their main reward, but share the rest: acting from normalised observations, the rollout
latent schedule, replay batches that update the observation normalizer, expert transitions, TD steps of ensemble
critics, the auxiliary "sim-to-real" critic, the actor's regularised objective, and checkpoint state. An agent
subclasses `LatentActorCritic`, builds its networks (a module with `normalizer`, `actor` and, when
`reg_coeff_aux > 0`, `aux_critic`), calls `_init_learning` with its optimizer groups and implements `_draw`,
`_learn`, the `infer_*` prompts, `_expert_tracking_latents` and `_latent_encoder` (which network encodes a state, for
export).

An update is split in two. `_draw` picks the batch (replay rows, expert frames) as raw tensors on the device;
`_learn` is everything else, a pure function of those tensors and the agent's device state, with no host
synchronisation. That split is what lets `_learn` be recorded once as a CUDA graph and replayed
(`ufo_core.agents.cuda_graph`); on a CPU, or with `train.cuda_graphs=false`, it simply runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ufo_core.agents.cuda_graph import GraphedStep
from ufo_core.agents.latent import RolloutLatents, ZBuffer
from ufo_core.export.modules import EncoderExport, ExportModule, PolicyExport
from ufo_core.nn import Critic, LatentEncoder, Optimizers, check_aux_scaling, concat, sample_action
from ufo_core.nn.config import LatentAgentConfig
from ufo_core.nn.precision import compile_networks, compiled_calls, set_compute_dtype
from ufo_core.protocols import AgentContext, Replay

Obs = Mapping[str, Tensor]
ParamGroups = dict[str, tuple[Any, float]]


class LatentActorCritic:
    name: ClassVar[str]
    cfg: LatentAgentConfig
    nets: nn.Module

    @classmethod
    def warmup_phases(cls, cfg: LatentAgentConfig) -> dict[str, int]:
        """None unless the algorithm has one (TeCH's TE-only pretraining)."""
        return {}

    def __init__(self, cfg: LatentAgentConfig, ctx: AgentContext, *, needs_expert: bool, expert_off: str):
        """`needs_expert`: whether this configuration reads expert motions; `expert_off`: the settings that
        turn that off, for the error a run without motion data gets."""
        if needs_expert and ctx.expert is None:
            raise ValueError(f"this {self.name} configuration needs motion data (--data or the robot's default "
                             f"dataset); to train without it set {expert_off}")
        self.aux = cfg.reg_coeff_aux > 0
        if self.aux:
            check_aux_scaling(cfg.aux_reward_scaling, ctx.aux_names)
        self.cfg, self.ctx, self.device = cfg, ctx, ctx.device
        self.generator = torch.Generator(device=self.device).manual_seed(ctx.seed + 10)
        self.z_buffer = ZBuffer(cfg.z_buffer_size, cfg.z_dim, self.device)
        self.rollout = RolloutLatents(cfg.z_dim, update_every=cfg.update_z_every_step,
                                      use_buffer=cfg.use_mix_rollout, expert_length=cfg.rollout_expert_length,
                                      expert_fraction=cfg.rollout_expert_fraction, device=self.device)

    def _init_learning(self, groups: ParamGroups) -> None:
        """Optimizers for `groups` (name → (parameters, learning rate)) plus the aux critic's, once `nets` exists;
        none for an agent that does not learn (`ctx.learns` false: rebuilt to act or be exported), to which they
        would only add set-up time (PyTorch's first optimizer imports its compiler stack: seconds)."""
        if self.aux:
            groups = groups | {"aux_critic": (self.nets.aux_critic.online.parameters(), self.cfg.lr_aux_critic)}
        self.optimizers: Optimizers | None = (Optimizers(groups, clip_grad_norm=self.cfg.clip_grad_norm)
                                              if self.ctx.learns else None)
        self.obs_keys = sorted(self.nets.normalizer.norms.keys())
        set_compute_dtype(self.nets, self.ctx.compute_dtype)
        if self.ctx.compile:
            compile_networks(self.nets)
        self._learner = GraphedStep(self._compiled_learn if self.ctx.compile else self._learn,
                                    enabled=self.ctx.cuda_graphs, generators=[self.generator])
        self._fresh_latents: Tensor | None = None  # the training latents `_learn` mixed, for the z buffer

    # ------------------------------------------------------------------ learning
    def update(self, replay: Replay) -> dict[str, Tensor]:
        self._learning_state()
        inputs, key = self._draw(replay)
        metrics = self._learner(inputs, key)
        if self._fresh_latents is not None:
            self.z_buffer.add(self._fresh_latents)
        return metrics

    def _compiled_learn(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        with compiled_calls():
            return self._learn(inputs)

    def _draw(self, replay: Replay) -> tuple[dict[str, Tensor], Any]:
        """(inputs, key): this update's raw batch as flat named tensors on the device, and the Python state
        `_learn` branches on (hashable; one CUDA graph per value)."""
        raise NotImplementedError

    def _learn(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        """One update from `_draw`'s tensors; returns 0-dim metric tensors. It may set `_fresh_latents`."""
        raise NotImplementedError

    # ------------------------------------------------------------------ acting
    def act(self, obs: Obs, z: Tensor, *, deterministic: bool = True) -> Tensor:
        with torch.no_grad():
            mean = self.nets.actor(concat(self.nets.normalizer(obs), self.cfg.actor.keys), z)
            return mean if deterministic else sample_action(mean, self.cfg.actor_std, None, self.generator)

    def rollout_latents(self, obs: Obs, episode_step: Tensor) -> Tensor:
        expert = self._expert_tracking_latents if self.cfg.rollout_expert_trajectories else None
        return self.rollout(episode_step, z_buffer=self.z_buffer, generator=self.generator, expert_latents=expert)

    def _expert_tracking_latents(self, k: int) -> Tensor:
        """(k, L, d): the tracking latents of k expert windows of L = rollout_expert_length steps."""
        raise NotImplementedError

    # ------------------------------------------------------------------ batches
    def _draw_replay(self, replay: Replay, *, future_keys: tuple[str, ...] = (),
                     future_mean: float = 10.0) -> dict[str, Tensor]:
        """A raw replay batch with the next (and, for `future_keys`, future) observations of every key."""
        return replay.sample(self.cfg.batch_size, generator=self.generator,
                             next_keys=tuple(f"obs/{k}" for k in self.obs_keys),
                             future_keys=tuple(f"obs/{k}" for k in future_keys), future_mean=future_mean)

    def _normalized(self, batch: Mapping[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """(obs, next_obs) of a replay batch, normalised after folding both into the normalizer. The normalizer
        learns from rollout observations only: expert frames would bias its statistics towards the motion data."""
        n = self.nets
        obs = {k: batch[f"obs/{k}"] for k in self.obs_keys}
        next_obs = {k: batch[f"next/obs/{k}"] for k in self.obs_keys}
        n.normalizer.update(obs)
        n.normalizer.update(next_obs)
        return n.normalizer(obs), n.normalizer(next_obs)

    def _draw_expert(self) -> dict[str, Tensor]:
        """Raw (obs, next obs) of batch_size // seq_length expert windows of seq_length steps, as
        "expert/obs/<k>" and "expert/next/<k>"."""
        cfg = self.cfg
        obs, nxt = self.ctx.expert.transitions(cfg.batch_size // cfg.seq_length, cfg.seq_length, self.obs_keys)
        return {f"expert/obs/{k}": v for k, v in obs.items()} | {f"expert/next/{k}": v for k, v in nxt.items()}

    def _expert_transitions(self, inputs: Mapping[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Normalised (obs, next obs) of the expert windows `_draw_expert` put into `inputs`."""
        pick = lambda prefix: {k[len(prefix):]: v for k, v in inputs.items() if k.startswith(prefix)}  # noqa: E731
        return self.nets.normalizer(pick("expert/obs/")), self.nets.normalizer(pick("expert/next/"))

    def _policy_action(self, obs: Obs, z: Tensor, *, mean: Tensor | None = None) -> Tensor:
        """a ~ π(obs, z) with the fixed, clipped exploration noise of TD targets and the actor loss. `mean`:
        π's mean at (obs, z) if already computed with the same weights (two TD targets of one update share
        it: the same arithmetic, one actor forward fewer; each still draws its own noise)."""
        cfg = self.cfg
        if mean is None:
            mean = self.nets.actor(concat(obs, cfg.actor.keys), z)
        return sample_action(mean, cfg.actor_std, cfg.stddev_clip, self.generator)

    # ------------------------------------------------------------------ critics and actor
    def _td_step(self, group: str, critic: Critic, reward: Tensor, *, obs: Obs, action: Tensor, z: Tensor,
                 next_obs: Obs, next_action: Tensor, discount: Tensor, pessimism: float) -> dict[str, Tensor]:
        """One TD step of `critic` (optimizer group `group`) on `reward`; metrics "<group>_loss", "<group>_q"."""
        loss, q = critic.loss(obs=obs, action=action, z=z, next_obs=next_obs, next_action=next_action,
                              reward=reward, discount=discount, pessimism=pessimism)
        self.optimizers.step([group], loss)
        return {f"{group}_loss": loss.detach(), f"{group}_q": q}

    def _aux_step(self, batch: Mapping[str, Tensor], **td: Tensor) -> dict[str, Tensor]:
        """The auxiliary critic's TD step on the scaled penalty reward of `batch` (no-op when it is off)."""
        if not self.aux:
            return {}
        reward = self.nets.aux_critic.reward(batch)
        return self._td_step("aux_critic", self.nets.aux_critic, reward, pessimism=self.cfg.aux_critic_pessimism,
                             **td) | {"aux_reward": reward.mean()}

    def _actor_step(self, obs: Obs, z: Tensor) -> dict[str, Tensor]:
        """The actor ascends its main value plus λ·|Q_main|·Q of each regularising critic (the scale makes
        the weights independent of the main value's units; `scale_reg=false` drops it)."""
        cfg = self.cfg
        action = self._policy_action(obs, z)
        q_main, metrics = self._actor_value(obs, z, action)
        loss = -q_main.mean()
        scale = q_main.abs().mean().detach() if cfg.scale_reg else 1.0
        regularisers = self._actor_regularisers()
        if self.aux:
            regularisers.append(("q_aux", cfg.reg_coeff_aux, self.nets.aux_critic))
        for metric, coef, critic in regularisers:
            q = critic.value(obs, z, action, cfg.actor_pessimism)
            loss = loss - coef * scale * q.mean()
            metrics[metric] = q.mean().detach()
        self.optimizers.step(["actor"], loss)
        return metrics | {"actor_loss": loss.detach()}

    def _actor_value(self, obs: Obs, z: Tensor, action: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """The main pessimistic value (B,) of `action`, differentiable in it, and its metrics."""
        raise NotImplementedError

    def _actor_regularisers(self) -> list[tuple[str, float, Critic]]:
        """(metric name, coefficient, critic) of the algorithm's own regularising critics."""
        return []

    def _update_aux_target(self) -> None:
        if self.aux:
            self.nets.aux_critic.update_target(self.cfg.critic_target_tau)

    # ------------------------------------------------------------------ export
    def export_modules(self) -> dict[str, ExportModule]:
        """The deployable networks as independent CPU copies (`ufo export` writes them to ONNX): "policy"
        (the actor's observation keys and z → the deterministic `act`) and "encoder" (the encoder's
        observation keys → z, as `infer_goal`), each with the observation normalizer inside."""
        n, cfg, dims = self.nets, self.cfg, self.ctx.obs_dims
        encoder, keys = self._latent_encoder()
        return {"policy": PolicyExport(n.normalizer, n.actor, cfg.actor.keys, dims, cfg.z_dim, self.ctx.action_dim),
                "encoder": EncoderExport(n.normalizer, encoder, keys, dims, cfg.z_dim)}

    def _latent_encoder(self) -> tuple[LatentEncoder, list[str]]:
        """The network that maps a state's normalised observations to its latent (what `infer_goal`
        applies) and the observation keys it reads, in order."""
        raise NotImplementedError

    # ------------------------------------------------------------------ checkpoints
    def _learning_state(self) -> Optimizers:
        """The optimizers, which an agent built not to learn lacks: `update` on one is an error."""
        if self.optimizers is None:
            raise RuntimeError(f"this {self.name} agent was built not to learn (AgentContext.learns=False): it "
                               "has no optimizers to step; build it with learns=True to train")
        return self.optimizers

    def state_dict(self) -> dict[str, Any]:
        """Everything a resume needs; an agent built not to learn has no optimizers to include, so its state
        cannot resume training (`load_state_dict` of a learning agent refuses it)."""
        learning = {} if self.optimizers is None else {"optimizers": self.optimizers.state_dict()}
        return {"nets": self.nets.state_dict(), **learning, "generator": self.generator.get_state(),
                "z_buffer": self.z_buffer.state_dict(), "rollout": self.rollout.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()`; an agent built not to learn skips the optimizers'."""
        if self.optimizers is not None and "optimizers" not in state:
            raise ValueError(f"this {self.name} state has no optimizers (it was saved by an agent built not to "
                             "learn), so it cannot resume training: resume from a checkpoint of the run")
        self._learner.reset()
        self.nets.load_state_dict(state["nets"])
        if self.optimizers is not None:
            self.optimizers.load_state_dict(state["optimizers"])
        self.generator.set_state(state["generator"].cpu())
        self.z_buffer.load_state_dict(state["z_buffer"])
        self.rollout.load_state_dict(state["rollout"])
