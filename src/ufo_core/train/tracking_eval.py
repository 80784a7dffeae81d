"""Tracking evaluation during training, feeding motion priorities back to the clip sampler.

Every `train.eval_every` transitions the training clips (cut into 10 s segments, at most `eval_segments`,
each in its own world of a separate environment without domain randomisation or noise) are tracked with the
agent's tracking latents. Each clip's EMD, averaged over its segments, becomes its priority
2^(2·clip(EMD, 0.5, 2)) (the reference's "exp" mode): clips the policy tracks badly are drawn more often,
for resets and expert windows alike, but only within their dataset (the sampler keeps the fixed dataset
ratio). The priorities are part of the environment's checkpointed state, so a resumed run keeps them (the
reference lost them, dossier 10).
"""

from __future__ import annotations

import numpy as np

from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.eval.episodes import agent_policy, eval_env_config
from ufo_core.eval.metrics import FallCriteria, aggregate_tracking
from ufo_core.eval.suites import TrackingEpisodes
from ufo_core.protocols import Agent
from ufo_core.train.config import TrainConfig

PRIORITY_RANGE = (0.5, 2.0)
PRIORITY_SCALE = 2.0
SEGMENT_S = 10.0


def emd_priorities(emd: np.ndarray) -> np.ndarray:
    """π = 2^(scale·clip(EMD, 0.5, 2)) ∈ [2, 16]."""
    return 2.0 ** (PRIORITY_SCALE * np.clip(emd, *PRIORITY_RANGE))


class TrainingEval:
    def __init__(self, env: HumanoidEnv, cfg: TrainConfig, device):
        """`env`: the training environment, whose clips are scored and whose sampler gets the priorities."""
        self.train_env, self.cfg, self.device = env, cfg, device

        def make_env(worlds: int, steps: int, clips) -> HumanoidEnv:
            env_cfg = eval_env_config(env.cfg, num_worlds=worlds, episode_steps=steps, backend=env.cfg.backend,
                                      seed=env.cfg.seed)
            return HumanoidEnv(env.robot, env_cfg, env.library, clips=clips)

        self.episodes = TrackingEpisodes(env.clips, make_env, control_hz=env.cfg.control_hz, segment_s=SEGMENT_S,
                                         max_segments=cfg.eval_segments)

    def __call__(self, agent: Agent) -> dict[str, float]:
        """Score the clips, update the sampler's priorities; returns the "eval/..." metrics of the log row."""
        episodes = self.episodes
        z = episodes.latents(agent, self.device)
        results, rollout, _ = episodes.score(agent_policy(agent), z, self.device, FallCriteria())
        summary = aggregate_tracking(results)
        if self.cfg.prioritize:
            ids, emd = episodes.clip_means(results, "emd")
            self.train_env.sampler.update_priorities(ids, emd_priorities(emd))
        return {"eval/mae": summary["mae"]["mean"], "eval/emd": summary["emd"]["mean"],
                "eval/fall_rate": summary["fall_rate"], "eval/segments": float(len(results)),
                "time/eval_s": rollout.seconds}
