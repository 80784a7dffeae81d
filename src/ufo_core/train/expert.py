"""Expert windows: runs of consecutive motion frames as observations in the environment's layout.

Algorithms use them for the discriminator, for expert-window latents and for expert-tracking rollouts.
Clips are drawn by the environment's sampler, so the manifest's fixed dataset ratio holds for expert data
too (the reference drew expert windows by merged priorities, which ignored the ratio), and priorities set by
evaluation steer expert data the same way they steer resets.
"""

from __future__ import annotations

import torch

from ufo_core.env.humanoid import HumanoidEnv


class ExpertMotions:
    def __init__(self, env: HumanoidEnv, *, seed: int, device: torch.device | None = None):
        """Windows are gathered on the environment's device and delivered on `device` (the learner's)."""
        if env.motions is None:
            raise ValueError("expert windows need an environment built with a motion library")
        self.env = env
        self.device = torch.device(device) if device is not None else env.device
        self.generator = torch.Generator(device=env.device).manual_seed(seed)

    def windows(self, n: int, length: int) -> dict[str, torch.Tensor]:
        """n windows of `length` consecutive frames: each key has shape (n, length, dim). A window starts
        uniformly inside its clip; clips shorter than the window repeat their last frame."""
        m, dev = self.env.motions, self.env.device
        clips = torch.as_tensor(self.env.sampler.sample(n), device=dev)
        room = (m.length[clips] - length + 1).clamp(min=1)
        start = (torch.rand(n, generator=self.generator, device=dev) * room).long()
        frames = start[:, None] + torch.arange(length, device=dev)
        flat = m.flat_index(clips[:, None].expand(-1, length).reshape(-1), frames.reshape(-1))
        obs = self.env.reference_observations(flat)
        return {k: v.reshape(n, length, *v.shape[1:]).to(self.device) for k, v in obs.items()}

    def transitions(self, windows: int, seq_length: int, keys) -> tuple[dict[str, torch.Tensor],
                                                                        dict[str, torch.Tensor]]:
        """(obs, next obs) of `windows` × `seq_length` expert steps, flattened window-major (raw; the given
        keys that motion frames have)."""
        frames = self.windows(windows, seq_length + 1)
        obs = {k: frames[k][:, :-1].reshape(windows * seq_length, -1) for k in keys if k in frames}
        nxt = {k: frames[k][:, 1:].reshape(windows * seq_length, -1) for k in keys if k in frames}
        return obs, nxt

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"].cpu())
