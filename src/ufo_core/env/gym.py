"""A gymnasium `VectorEnv` face over HumanoidEnv, for tools that speak gymnasium (numpy in, numpy out).

Rewards are zero: this is an unsupervised setting; the auxiliary terms come in `infos["aux"]`. Finished
worlds reset in the same step (gymnasium's SAME_STEP autoreset), with the last observation of the ended
episode in `infos["final_obs"]` and a mask in `infos["_final_obs"]`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from ufo_core.env.humanoid import HumanoidEnv


class GymVectorEnv(gym.vector.VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env: HumanoidEnv):
        self.env = env
        self.num_envs = env.num_envs
        n = env.spec.num_joints
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.single_observation_space = gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, (d,), np.float32) for k, d in env.observation_dims.items()})
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.env.generator.manual_seed(seed)
        return _numpy(self.env.reset()), {}

    def step(self, actions):
        result = self.env.step(torch.as_tensor(np.asarray(actions), dtype=torch.float32))
        infos: dict = {"aux": _numpy(result.aux)}
        done = (result.terminated | result.truncated).cpu().numpy()
        if result.final_observation is not None:
            final = np.full(self.num_envs, None, dtype=object)
            rows = {k: v.cpu().numpy() for k, v in result.final_observation.items()}
            for j, i in enumerate(np.flatnonzero(done)):
                final[i] = {k: v[j] for k, v in rows.items()}
            infos["final_obs"], infos["_final_obs"] = final, done
        return (_numpy(result.obs), np.zeros(self.num_envs, np.float32), result.terminated.cpu().numpy(),
                result.truncated.cpu().numpy(), infos)


def _numpy(tensors: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy() for k, v in tensors.items()}
