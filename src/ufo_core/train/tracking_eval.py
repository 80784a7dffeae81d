"""Tracking evaluation during training, feeding window priorities back to the sampler.

Every `train.eval_every` transitions the training clips (cut into their 10 s windows, at most
`eval_segments` of them, each in its own world of a separate environment without domain randomisation or
noise) are tracked with the agent's tracking latents. Each window's EMD becomes its priority
2^(2·clip(EMD, 0.5, 2)) (the reference's "exp" mode, which scored its motions, themselves 10 s windows):
windows the policy tracks badly are drawn more often, for resets and expert runs alike, but only within their
dataset (the sampler keeps the fixed dataset ratio). Windows left out by `eval_segments` keep their
priority. The priorities are part of the environment's checkpointed state, so a resumed run keeps them (the
reference lost them, dossier 10).

Besides the joint errors the row gets the posture of the policy (`ufo_core.eval.metrics`): fall rate, mean and
median time to fall, share of upright frames, root height and orientation errors. The trainer evaluates once
before its first step (the untrained policy, as the reference does, so the sampler has priorities from the
start); that evaluation also scores the default-pose baseline, whose numbers go to the same row under
``baseline/default_pose/...`` (the learning curves draw them as a line).
"""

from __future__ import annotations

import numpy as np

from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.eval.episodes import agent_policy, default_pose_policy, eval_env_config
from ufo_core.eval.metrics import FallCriteria, aggregate_tracking
from ufo_core.eval.suites import TrackingEpisodes
from ufo_core.motion.windows import WINDOW_S
from ufo_core.protocols import Agent
from ufo_core.train.config import TrainConfig

PRIORITY_RANGE = (0.5, 2.0)
PRIORITY_SCALE = 2.0
SEGMENT_S = WINDOW_S  # a segment is a sampler window, so that its score is that window's priority
#: prefix of the default-pose baseline's metrics in the step-0 row (`baseline/default_pose/fall_rate`, ...)
DEFAULT_POSE_PREFIX = "baseline/default_pose/"


def summary_metrics(summary: dict, prefix: str = "eval/") -> dict[str, float]:
    """The log-row metrics of an `aggregate_tracking` summary; a statistic without a value (e.g. the pre-fall
    MAE when every segment fell at its first step) is left out rather than written as NaN."""
    values = {"mae": summary["mae"]["mean"], "emd": summary["emd"]["mean"], "fall_rate": summary["fall_rate"],
              "time_to_fall_s": summary["time_to_fall_s"]["mean"],
              "time_to_fall_median_s": summary["time_to_fall_s"]["median"],
              "upright_share": summary["upright_share"]["mean"], "root_height_err": summary["root_height_err"]["mean"],
              "root_rot_err": summary["root_rot_err"]["mean"], "pre_fall_mae": summary["pre_fall_mae"]["mean"]}
    return {prefix + k: float(v) for k, v in values.items() if v is not None}


def emd_priorities(emd: np.ndarray) -> np.ndarray:
    """π = 2^(scale·clip(EMD, 0.5, 2)) ∈ [2, 16]."""
    return 2.0 ** (PRIORITY_SCALE * np.clip(emd, *PRIORITY_RANGE))


class TrainingEval:
    def __init__(self, env: HumanoidEnv, cfg: TrainConfig, device):
        """`env`: the training environment, whose clips' windows are scored and whose sampler gets the
        priorities."""
        self.train_env, self.cfg, self.device = env, cfg, device

        def make_env(worlds: int, steps: int, clips) -> HumanoidEnv:
            env_cfg = eval_env_config(env.cfg, num_worlds=worlds, episode_steps=steps, backend=env.cfg.backend,
                                      seed=env.cfg.seed)
            return HumanoidEnv(env.robot, env_cfg, env.library, clips=clips)

        self.episodes = TrackingEpisodes(env.clips, make_env, control_hz=env.cfg.control_hz, segment_s=SEGMENT_S,
                                         max_segments=cfg.eval_segments)
        self.window_ids = self.segment_windows()

    def segment_windows(self) -> np.ndarray:
        """The sampler window (an index into `library.windows(env.clips)`) each evaluated segment is."""
        index = self.train_env.library.windows(self.train_env.clips).index()
        missing = [(g.clip, g.start) for g in self.episodes.segments if (g.clip, g.start) not in index]
        if missing:  # cut_segments and cut_windows disagree: a bug, not bad input
            raise RuntimeError(f"evaluation segments {missing[:3]} are no sampler windows")
        return np.array([index[(g.clip, g.start)] for g in self.episodes.segments], dtype=np.int64)

    def __call__(self, agent: Agent, *, default_pose: bool = False) -> dict[str, float]:
        """Score the clips, update the sampler's priorities; returns the "eval/..." metrics of the log row, and
        with `default_pose` the default-pose baseline's on the same segments ("baseline/default_pose/...")."""
        episodes = self.episodes
        z = episodes.latents(agent, self.device)
        results, rollout, _ = episodes.score(agent_policy(agent), z, self.device, FallCriteria())
        if self.cfg.prioritize:
            emd = np.array([r.emd for r in results])
            self.train_env.sampler.update_priorities(self.window_ids, emd_priorities(emd))
        row = summary_metrics(aggregate_tracking(results)) | {"eval/segments": float(len(results))}
        seconds = rollout.seconds
        if default_pose:
            still, still_rollout, _ = episodes.score(default_pose_policy(self.train_env.spec.num_joints), z,
                                                     self.device, FallCriteria())
            row |= summary_metrics(aggregate_tracking(still), DEFAULT_POSE_PREFIX)
            seconds += still_rollout.seconds
        return row | {"time/eval_s": seconds}
