"""Latent z tools that every z-conditioned algorithm shares: sphere sampling, the mixture of goal, expert
and random latents used for training, relabeling of stored rollout latents, and the z buffer that feeds
training mixtures back to rollouts.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ufo_core.nn.layers import project_z


def sample_sphere(n: int, dim: int, *, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """n points uniform on the sphere of radius √dim (the latent space of FB and TeCH)."""
    return project_z(torch.randn(n, dim, generator=generator, device=device))


def window_latents(embeddings: torch.Tensor, seq_length: int, *, project: bool = True) -> torch.Tensor:
    """Latents of consecutive windows: (W·seq, d) embeddings, window-major → the mean over each window
    (projected onto the sphere unless `project` is off), repeated for each step of its window (W·seq, d). How
    expert windows become expert latents."""
    z = embeddings.view(-1, seq_length, embeddings.shape[-1]).mean(1)
    return (project_z(z) if project else z).repeat_interleave(seq_length, dim=0)


def mix_latents(goal: torch.Tensor, expert: torch.Tensor, *, goal_ratio: float, expert_ratio: float,
                generator: torch.Generator) -> torch.Tensor:
    """Per sample, a goal latent with probability `goal_ratio`, an expert-window latent with `expert_ratio`,
    else a random sphere point. Goal and expert rows are used in a random order so that a sample's latent is
    not the encoding of its own next state."""
    n, dim, device = goal.shape[0], goal.shape[1], goal.device
    if goal_ratio < 0 or expert_ratio < 0 or goal_ratio + expert_ratio > 1:
        raise ValueError(f"goal_ratio {goal_ratio} and expert_ratio {expert_ratio} must be ≥ 0 with a sum ≤ 1")
    if expert.shape[0] < n:
        raise ValueError(f"{expert.shape[0]} expert latents for a batch of {n}: need at least one per sample")
    u = torch.rand(n, generator=generator, device=device)
    out = sample_sphere(n, dim, generator=generator, device=device)
    goal_rows = goal[torch.randperm(n, generator=generator, device=device)]
    expert_rows = expert[torch.randperm(expert.shape[0], generator=generator, device=device)[:n]]
    out = torch.where((u < goal_ratio)[:, None], goal_rows, out)
    return torch.where(((u >= goal_ratio) & (u < goal_ratio + expert_ratio))[:, None], expert_rows, out)


def relabel(stored: torch.Tensor, mixed: torch.Tensor, ratio: float, *, generator: torch.Generator) -> torch.Tensor:
    """Replace each stored rollout latent by the freshly mixed one with probability `ratio`."""
    keep = torch.rand(stored.shape[0], generator=generator, device=stored.device) >= ratio
    return torch.where(keep[:, None], stored, mixed)


class ZBuffer:
    """Ring buffer of recent training latents; rollouts draw from it so that they visit what is trained on."""

    def __init__(self, capacity: int, dim: int, device: torch.device):
        self.storage = torch.zeros(capacity, dim, device=device)
        self.size = 0
        self.cursor = 0

    def add(self, z: torch.Tensor) -> None:
        z = z.detach().to(self.storage.dtype)[-self.storage.shape[0]:]
        idx = (self.cursor + torch.arange(z.shape[0], device=z.device)) % self.storage.shape[0]
        self.storage[idx] = z
        self.cursor = (self.cursor + z.shape[0]) % self.storage.shape[0]
        self.size = min(self.size + z.shape[0], self.storage.shape[0])

    def sample(self, n: int, *, generator: torch.Generator) -> torch.Tensor:
        if self.size == 0:
            raise ValueError("the z buffer is empty")
        idx = torch.randint(self.size, (n,), generator=generator, device=self.storage.device)
        return self.storage[idx]

    def state_dict(self) -> dict:
        return {"storage": self.storage.clone(), "size": self.size, "cursor": self.cursor}

    def load_state_dict(self, state: dict) -> None:
        self.storage.copy_(state["storage"])
        self.size, self.cursor = int(state["size"]), int(state["cursor"])


class RolloutLatents:
    """The latent each world acts with. A world's latent is redrawn every `update_every` steps of its
    episode, from the z buffer (what training uses) or the sphere. Every `expert_length` steps, an
    `expert_fraction` of the worlds at that boundary (drawn without replacement; the reference drew with
    replacement, so fewer distinct worlds tracked) follow an expert window's latents instead, one per step,
    from `expert_latents(k) -> (k, expert_length, d)`."""

    def __init__(self, dim: int, *, update_every: int, use_buffer: bool, expert_length: int,
                 expert_fraction: float, device: torch.device):
        self.dim, self.update_every, self.use_buffer = dim, update_every, use_buffer
        self.expert_length, self.expert_fraction, self.device = expert_length, expert_fraction, device
        self.state: dict[str, torch.Tensor] | None = None

    def __call__(self, episode_step: torch.Tensor, *, z_buffer: ZBuffer, generator: torch.Generator,
                 expert_latents: Callable[[int], torch.Tensor] | None) -> torch.Tensor:
        num = episode_step.shape[0]
        if self.state is None:
            self.state = {"z": torch.zeros(num, self.dim, device=self.device),
                          "expert_z": torch.zeros(num, self.expert_length, self.dim, device=self.device),
                          "tracking": torch.zeros(num, dtype=torch.bool, device=self.device)}
        r = self.state
        redraw = episode_step % self.update_every == 0
        fresh = (z_buffer.sample(num, generator=generator) if self.use_buffer and z_buffer.size
                 else sample_sphere(num, self.dim, generator=generator, device=self.device))
        r["z"] = torch.where(redraw[:, None], fresh, r["z"])
        if expert_latents is None or self.expert_fraction == 0:
            return r["z"]
        boundary = torch.nonzero(episode_step % self.expert_length == 0).flatten()
        if boundary.numel():
            r["tracking"][boundary] = False
            k = round(self.expert_fraction * boundary.numel())
            if k:
                chosen = boundary[torch.randperm(boundary.numel(), generator=generator, device=self.device)[:k]]
                r["tracking"][chosen] = True
                r["expert_z"][chosen] = expert_latents(k)
        phase = (episode_step % self.expert_length).long()
        tracked = r["expert_z"][torch.arange(num, device=self.device), phase]
        return torch.where(r["tracking"][:, None], tracked, r["z"])

    def state_dict(self) -> dict | None:
        return self.state

    def load_state_dict(self, state: dict | None) -> None:
        self.state = None if state is None else {k: v.to(self.device) for k, v in state.items()}
