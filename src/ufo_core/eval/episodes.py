"""Evaluation episodes: every episode in its own world, all stepped together, with per-world latents.

Tracking cuts each clip into segments (10 s by default, as the reference's training data were cut) so that
one batch of worlds covers a whole motion set; each world starts at its segment's first frame and follows
the latents inferred from the segment's reference frames. Goal and reward episodes hold one latent per world.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from ufo_core.env.config import DomainRandomization, EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.progress import progress_bar
from ufo_core.protocols import Agent

#: acts for every world: (observations, latents (W, d)) → actions (W, n)
Policy = Callable[[Mapping[str, Tensor], Tensor], Tensor]


def eval_env_config(base: EnvConfig, *, num_worlds: int, episode_steps: int, backend: str, seed: int,
                    domain_rand: bool = False, noise: bool = False) -> EnvConfig:
    """The training environment's config for evaluation: domain randomisation and observation noise off unless
    asked (the reference evaluated with both on, dossier 10), no early termination, and episodes long enough
    that no world is reset by a time-out inside `episode_steps`."""
    return EnvConfig.from_data({
        **base.model_dump(), "num_envs": num_worlds, "backend": backend, "fall_height_fraction": None,
        "episode_s": (episode_steps + 1) / base.control_hz, "seed": seed,
        "domain_rand": (base.domain_rand if domain_rand else DomainRandomization.off()).model_dump(),
        "noise": {**base.noise.model_dump(), "enabled": noise and base.noise.enabled}})


@dataclass(frozen=True)
class Segment:
    """Frames [start, start + length) of clip `clip` (an index into the environment's `clips`)."""

    clip: int
    start: int
    length: int


def cut_segments(lengths: list[int], segment_steps: int | None, *, min_steps: int) -> list[Segment]:
    """Consecutive segments of `segment_steps` frames per clip (whole clips when None); a tail shorter than
    `min_steps` is dropped unless it is the whole clip (a clip of fewer than 2 frames has nothing to track)."""
    out = []
    for c, n in enumerate(lengths):
        size = n if segment_steps is None else segment_steps
        for start in range(0, n, size):
            length = min(size, n - start)
            if length >= 2 and (length >= min_steps or start == 0):
                out.append(Segment(c, start, length))
    return out


@dataclass
class Rollout:
    """What the worlds did. Frame 0 is the start state; frame t+1 follows the t-th action."""

    qpos: Tensor  # (W, T, nq) on the CPU
    recorded: Tensor | None  # (W, T − 1) values of `record` after each step, when asked
    seconds: float  # wall time of the stepping loop


def agent_policy(agent: Agent) -> Policy:
    return lambda obs, z: agent.act(obs, z, deterministic=True)


def default_pose_policy(num_joints: int) -> Policy:
    """The "hold the default pose" baseline: action 0 is the default joint target (plus any DR offset)."""
    return lambda obs, z: torch.zeros(z.shape[0], num_joints, device=z.device)


def run_episodes(env: HumanoidEnv, policy: Policy, latents: Tensor, steps: int, *,
                 start_frames: Tensor | None = None, device: torch.device,
                 record: Callable[[HumanoidEnv], Tensor] | None = None) -> Rollout:
    """Reset every world (to `start_frames`, flat motion indices, or the default pose) and step `steps` times.
    `latents`: (W, d) held fixed, or (W, steps, d) one per step."""
    ids = torch.arange(env.num_envs, device=env.device)
    obs = env.reset_to(ids, start_frames)
    frames = [env.backend.state().qpos.cpu()]
    recorded = []
    clock = time.perf_counter()
    with progress_bar(f"{env.num_envs} episodes", steps, unit="steps") as advance:
        for t in range(steps):
            z = latents if latents.dim() == 2 else latents[:, t]
            action = policy({k: v.to(device) for k, v in obs.items()}, z.to(device))
            obs = env.step(action).obs
            frames.append(env.backend.state().qpos.cpu())
            if record is not None:
                recorded.append(record(env).detach().cpu())
            advance(1)
    return Rollout(qpos=torch.stack(frames, dim=1), recorded=torch.stack(recorded, dim=1) if record else None,
                   seconds=time.perf_counter() - clock)


def segment_frames(env: HumanoidEnv, segments: list[Segment]) -> tuple[Tensor, Tensor]:
    """(flat frame indices (W, T) padded by repeating each segment's last frame, lengths (W,))."""
    m = env.motions
    lengths = torch.tensor([s.length for s in segments], device=env.device)
    t = torch.arange(int(lengths.max()), device=env.device)
    start = torch.stack([m.start[s.clip] + s.start for s in segments])
    return start[:, None] + torch.minimum(t[None], lengths[:, None] - 1), lengths


def tracking_latents(agent: Agent, env: HumanoidEnv, flat: Tensor, lengths: Tensor, *,
                     device: torch.device) -> Tensor:
    """(W, T − 1, d): the agent's tracking latent for each step of each segment, inferred from that segment's
    reference frames alone (step t aims at frame t + 1); steps past a segment's end repeat its last latent."""
    out = []
    for w in range(flat.shape[0]):
        n = int(lengths[w])
        obs = env.reference_observations(flat[w, :n])
        z = agent.infer_tracking({k: v.to(device) for k, v in obs.items()})[: n - 1]
        out.append(torch.cat([z, z[-1:].expand(flat.shape[1] - n, -1)]))
    return torch.stack(out)
