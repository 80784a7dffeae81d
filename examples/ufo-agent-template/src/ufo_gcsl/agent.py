"""GCSL: goal-conditioned supervised learning (hindsight behaviour cloning) as a ufo agent.

Whatever a rollout did, it reached the states it reached: (s_t, a_t, s_{t+k}) from one trajectory is a correct
demonstration of "how to get from s_t towards s_{t+k}". So, with no reward and no action labels:

* learn: sample transitions with a hindsight goal s_{t+k} of the same episode (k ≥ 1 geometric, mean
  `future_mean`, which the replay buffer draws), encode it into z = E(s_{t+k}) on the sphere of radius √d, and
  regress the stored action: loss = mean (π(s_t, z) − a_t)². The encoder and the policy learn together.
* act: π(s, z) with z the encoding of the goal; rollouts add Gaussian noise of `actor_std`.
* rollout latents: each world holds a latent for `update_z_every_step` steps of its episode, drawn from the
  recent training latents (encodings of replay states, refreshed by every update) or, before the first update,
  uniformly on the sphere.

The trainer knows only the Agent protocol (`ufo_core.protocols.Agent`); everything else here is ufo's public
building blocks: `ufo_core.nn` (networks, normalizer, optimizers) and `ufo_core.agents.latent` (latent schedule).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ufo_core.agents.latent import RolloutLatents, ZBuffer
from ufo_core.errors import UnsupportedTaskError
from ufo_core.export.modules import EncoderExport, ExportModule, PolicyExport
from ufo_core.nn import ObsNormalizer, Optimizers, build_actor, build_encoder, check_keys, concat, sample_action
from ufo_core.protocols import AgentContext, Replay
from ufo_gcsl.config import PRESETS, GCSLConfig

Obs = Mapping[str, Tensor]




class GCSLNetworks(nn.Module):
    """Every learned or running quantity in one module: one state dict, and one thing to export."""

    def __init__(self, cfg: GCSLConfig, obs_dims: dict[str, int], action_dim: int):
        super().__init__()
        keys = check_keys("GCSL", [*cfg.encoder.keys, *cfg.actor.keys], obs_dims)  # clear error if one is missing
        self.normalizer = ObsNormalizer(keys, cfg.normalizer_momentum)
        self.encoder = build_encoder(cfg.encoder, obs_dims, cfg.z_dim)  # output on the sphere of radius √z_dim
        self.actor = build_actor(cfg.actor, obs_dims, cfg.z_dim, action_dim)  # mean action in (−1, 1)


class GCSLAgent:
    name: ClassVar[str] = "gcsl"  # what `ufo train --algo` takes
    Config: ClassVar[type[GCSLConfig]] = GCSLConfig
    headline_metrics: ClassVar[tuple[str, ...]] = ("bc_loss", "goal_offset")  # what `ufo train` prints per row

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return PRESETS

    @classmethod
    def warmup_phases(cls, cfg: GCSLConfig) -> dict[str, int]:
        """None: the policy learns from the first update on."""
        return {}

    def __init__(self, cfg: GCSLConfig, ctx: AgentContext):
        self.cfg, self.ctx, self.device = cfg, ctx, ctx.device
        self.nets = GCSLNetworks(cfg, ctx.obs_dims, ctx.action_dim).to(self.device)
        self.obs_keys = sorted(self.nets.normalizer.norms.keys())
        self.optimizers = Optimizers({"encoder": (self.nets.encoder.parameters(), cfg.lr_encoder),
                                      "actor": (self.nets.actor.parameters(), cfg.lr_actor)})
        # the agent's own random stream (exploration noise, replay draws, latents): checkpointed, so resumes are exact
        self.generator = torch.Generator(device=self.device).manual_seed(ctx.seed + 10)
        self.z_buffer = ZBuffer(cfg.z_buffer_size, cfg.z_dim, self.device)
        self.rollout = RolloutLatents(cfg.z_dim, update_every=cfg.update_z_every_step, use_buffer=True,
                                      expert_length=1, expert_fraction=0.0, device=self.device)

    def _encode(self, normalized: Obs) -> Tensor:
        return self.nets.encoder(concat(normalized, self.cfg.encoder.keys))

    # ------------------------------------------------------------------ acting
    def rollout_latents(self, obs: Obs, episode_step: Tensor) -> Tensor:
        return self.rollout(episode_step, z_buffer=self.z_buffer, generator=self.generator, expert_latents=None)

    def act(self, obs: Obs, z: Tensor, *, deterministic: bool = True) -> Tensor:
        with torch.no_grad():
            mean = self.nets.actor(concat(self.nets.normalizer(obs), self.cfg.actor.keys), z)
            return mean if deterministic else sample_action(mean, self.cfg.actor_std, None, self.generator)

    # ------------------------------------------------------------------ learning
    def update(self, replay: Replay) -> dict[str, Tensor]:
        cfg, n = self.cfg, self.nets
        batch = replay.sample(cfg.batch_size, generator=self.generator, future_mean=cfg.future_mean,
                              future_keys=tuple(f"obs/{k}" for k in cfg.encoder.keys))
        obs = {k: batch[f"obs/{k}"] for k in self.obs_keys}
        n.normalizer.update(obs)  # running statistics of rollout observations
        goal = n.normalizer({k: batch[f"future/obs/{k}"] for k in cfg.encoder.keys})

        z = self._encode(goal)
        predicted = n.actor(concat(n.normalizer(obs), cfg.actor.keys), z)
        loss = F.mse_loss(predicted, batch["action"])
        self.optimizers.step(["encoder", "actor"], loss)
        self.z_buffer.add(z.detach())  # what rollouts will act with
        # detached 0-dim tensors: the trainer syncs with the device only when it writes a metrics row
        return {"bc_loss": loss.detach(), "goal_offset": batch["future_offset"].float().mean()}

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def infer_goal(self, obs: Obs) -> Tensor:
        """z = E(s_g), one per goal state (dict of (N, dim))."""
        return self._encode(self.nets.normalizer(obs))

    def infer_tracking(self, obs: Obs) -> Tensor:
        """z_t = E(s_{t+1}) over a motion's T frames: step t aims at the next frame (the last frame repeats)."""
        z = self.infer_goal(obs)
        return torch.cat([z[1:], z[-1:]])

    def infer_reward(self, obs: Obs, rewards: Tensor) -> Tensor:
        """Not supported: GCSL learns no value of a reward."""
        raise UnsupportedTaskError("GCSL has no reward prompting: it learns to reach goals, not the value of a "
                                   "reward. Use a goal or tracking prompt, or an agent that supports rewards "
                                   "(e.g. --algo fb).")

    # ------------------------------------------------------------------ export
    def export_modules(self) -> dict[str, ExportModule]:
        """What `ufo export` writes to ONNX: the deterministic `act` and the goal encoder `infer_goal`, each with
        the normalizer inside (CPU copies: exporting never touches the agent)."""
        n, cfg, dims = self.nets, self.cfg, self.ctx.obs_dims
        return {"policy": PolicyExport(n.normalizer, n.actor, cfg.actor.keys, dims, cfg.z_dim, self.ctx.action_dim),
                "encoder": EncoderExport(n.normalizer, n.encoder, cfg.encoder.keys, dims, cfg.z_dim)}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything the next update and rollout depend on, so a resumed run continues like an unbroken one."""
        return {"nets": self.nets.state_dict(), "optimizers": self.optimizers.state_dict(),
                "generator": self.generator.get_state(), "z_buffer": self.z_buffer.state_dict(),
                "rollout": self.rollout.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        self.optimizers.load_state_dict(state["optimizers"])
        self.generator.set_state(state["generator"].cpu())  # checkpoints load on the CPU
        self.z_buffer.load_state_dict(state["z_buffer"])
        self.rollout.load_state_dict(state["rollout"])
