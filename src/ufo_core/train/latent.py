"""Latent z tools that every z-conditioned algorithm shares: sphere sampling, the mixture of goal, expert
and random latents used for training, relabeling of stored rollout latents, and the z buffer that feeds
training mixtures back to rollouts.
"""

from __future__ import annotations

import torch

from ufo_core.nn.layers import project_z


def sample_sphere(n: int, dim: int, *, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """n points uniform on the sphere of radius √dim (the latent space of FB and TeCH)."""
    return project_z(torch.randn(n, dim, generator=generator, device=device))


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
