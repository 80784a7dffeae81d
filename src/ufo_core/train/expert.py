"""Expert windows: runs of consecutive motion frames as observations in the environment's layout.

Algorithms use them for the discriminator, for expert-window latents and for expert-tracking rollouts.
The clips' 10 s windows are drawn with the environment sampler's probabilities, so the manifest's fixed dataset
ratio holds for expert data too (the reference drew expert windows by merged priorities, which ignored the
ratio), and priorities set by evaluation steer expert data the same way they steer resets. A run starts
uniformly inside its 10 s window and stays inside it, as the reference's did inside its motions (which were
such windows).

Everything happens on the learner's device: the motion frames are copied there when the simulator runs
elsewhere, and clips are drawn by inverse CDF on the device, so that an update never waits for the host.
"""

from __future__ import annotations

import numpy as np
import torch

from ufo_core.env.humanoid import HumanoidEnv


class ExpertMotions:
    def __init__(self, env: HumanoidEnv, *, seed: int, device: torch.device | None = None):
        """Windows are gathered and delivered on `device` (the learner's; default the environment's)."""
        if env.motions is None:
            raise ValueError("expert windows need an environment built with a motion library")
        self.env = env
        self.device = torch.device(device) if device is not None else env.device
        self.motions = env.motions if env.device == self.device else env.motions.to(self.device)
        self.default_pos = env.default_pos.to(self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self._priorities: np.ndarray | None = None  # the sampler priorities `_cdf` was built from
        self._cdf = torch.zeros(0)

    def _window_cdf(self) -> torch.Tensor:
        """The cumulative window probabilities on the device, rebuilt when evaluation changed the priorities."""
        sampler = self.env.sampler
        if self._priorities is None or not np.array_equal(self._priorities, sampler.priorities):
            self._priorities = np.array(sampler.priorities, copy=True)
            cdf = np.cumsum(sampler.probabilities())
            self._cdf = torch.as_tensor(cdf / cdf[-1], dtype=torch.float64, device=self.device)
        return self._cdf

    def windows(self, n: int, length: int) -> dict[str, torch.Tensor]:
        """n runs of `length` consecutive frames: each key has shape (n, length, dim). A run starts uniformly
        where it fits inside its 10 s window; a clip shorter than the run repeats its last frame."""
        m, dev = self.motions, self.device
        cdf = self._window_cdf()
        u = torch.rand(n, generator=self.generator, device=dev, dtype=torch.float64)
        windows = torch.searchsorted(cdf, u, right=True).clamp(max=cdf.numel() - 1)
        clips, start = m.window_frames(windows, torch.rand(n, generator=self.generator, device=dev), span=length)
        frames = start[:, None] + torch.arange(length, device=dev)
        flat = m.flat_index(clips[:, None].expand(-1, length).reshape(-1), frames.reshape(-1))
        obs = m.observations(flat, self.default_pos)
        return {k: v.reshape(n, length, *v.shape[1:]) for k, v in obs.items()}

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
