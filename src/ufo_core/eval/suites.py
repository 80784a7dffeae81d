"""The three zero-shot suites of a trained run: tracking, goal reaching and reward optimisation.

Each suite runs the trained policy and, in the same batch of worlds and with the same starts, two baselines
that any useful policy must beat: the agent freshly initialised with the run's seed ("untrained", which also
infers its own latents) and a policy that holds the default pose ("default_pose"). Evaluation runs without
domain randomisation or observation noise unless asked, every episode has its own world, and the latents
come from the agent's `infer_tracking`, `infer_goal` and `infer_reward`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from pydantic import Field

from ufo_core.config import StrictModel
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import UnsupportedTaskError
from ufo_core.eval import metrics
from ufo_core.eval.episodes import (
    Policy,
    Rollout,
    agent_policy,
    cut_segments,
    default_pose_policy,
    run_episodes,
    segment_frames,
    tracking_latents,
)
from ufo_core.eval.goals import GoalPose, GoalSelection
from ufo_core.eval.rewards import REWARDS, evaluate_reward, load_reward
from ufo_core.eval.task_state import TaskState
from ufo_core.eval.trained import EvalError, TrainedRun
from ufo_core.motion.library import LibraryClip
from ufo_core.protocols import Agent

SUITES = ("tracking", "goal", "reward")
POLICIES = ("trained", "untrained", "default_pose")


class EvalSettings(StrictModel):
    """How a run is evaluated; the defaults are the paper's protocol where it has one."""

    segment_s: float | None = Field(10.0, gt=0)  # tracking episodes: clips cut into segments (None: whole clips)
    max_segments: int | None = Field(None, ge=1)  # evenly spaced subset of segments, for quick looks
    goal_steps: int = Field(500, ge=1)
    goal_threshold: float = Field(0.1, gt=0)  # mean absolute joint error (rad) that counts as reached
    goals: GoalSelection = GoalSelection()
    reward_steps: int = Field(500, ge=1)
    reward_samples: int = Field(150_000, ge=1)  # motion frames the reward latent is regressed on
    rewards: list[str] = []  # built-in names or module:function; empty: every built-in reward
    fall: metrics.FallCriteria = metrics.FallCriteria()
    baselines: bool = True
    domain_rand: bool = False
    noise: bool = False
    backend: str = "auto"


@dataclass
class Recording:
    """The trained policy's episodes of a suite, for videos and per-step logs."""

    labels: list[str]
    qpos: torch.Tensor  # (W, T, nq) simulation
    reference: torch.Tensor | None  # (W, T, nq) what it should look like (tracking, goals), else None
    lengths: torch.Tensor  # (W,) valid frames
    per_step: torch.Tensor  # (W, T − 1) the per-step error or reward


class TrackingEpisodes:
    """Clips cut into segments, each tracked in its own world of one environment, with their references.
    `make_env(worlds, steps, clips)` builds that environment (evaluation settings, or the trainer's)."""

    def __init__(self, clips: list[LibraryClip], make_env, *, control_hz: float, segment_s: float | None,
                 max_segments: int | None):
        size = None if segment_s is None else round(segment_s * control_hz)
        if size is not None and size < 2:
            raise EvalError(f"segments of {segment_s} s are {size} frames at {control_hz:g} Hz; a segment needs at "
                            "least 2 frames (0 tracks whole clips)")
        segments = cut_segments([c.clip.num_frames for c in clips], size, min_steps=round(control_hz))
        if max_segments is not None and len(segments) > max_segments:
            segments = [segments[i] for i in np.linspace(0, len(segments) - 1, max_segments).round().astype(int)]
        if not segments:
            raise EvalError("the clips to track are all shorter than 2 frames: nothing to track")
        self.clips, self.segments = clips, segments
        self.steps = max(seg.length for seg in segments) - 1
        self.env: HumanoidEnv = make_env(len(segments), self.steps, clips)
        self.flat, lengths = segment_frames(self.env, segments)
        self.lengths = lengths.cpu()
        self.reference = self.env.frame_qpos(self.flat).cpu()
        self.labels = {"clips": [f"{clips[g.clip].clip.name}@{g.start}" for g in segments],
                       "datasets": [clips[g.clip].dataset for g in segments],
                       "splits": [clips[g.clip].split for g in segments]}

    def latents(self, agent: Agent, device: torch.device) -> torch.Tensor:
        return tracking_latents(agent, self.env, self.flat, self.lengths.to(self.env.device), device=device)

    def score(self, policy: Policy, latents: torch.Tensor, device: torch.device,
              fall: metrics.FallCriteria) -> tuple[list[metrics.TrackingResult], Rollout, np.ndarray]:
        """Run the segments once; (per-segment results, the rollout, per-step joint errors (W, T − 1))."""
        env = self.env
        rollout = run_episodes(env, policy, latents, self.steps, start_frames=self.flat[:, 0], device=device)
        addr = env.qpos_addr.cpu()
        # frame 0 is the reference's own start: score frames 1 .. L−1 (the reference tool's e_{t+1})
        q, q_ref = rollout.qpos[:, 1:, addr], self.reference[:, 1:, addr]
        results = metrics.tracking_metrics(q, q_ref, rollout.qpos[:, 1:, :3], self.reference[:, 1:, :3],
                                           standing_height=env.spec.standing_height, lengths=self.lengths - 1,
                                           criteria=fall, root_quat=rollout.qpos[:, 1:, 3:7],
                                           root_quat_ref=self.reference[:, 1:, 3:7], dt=env.dt, **self.labels)
        return results, rollout, metrics.joint_abs_error(q, q_ref)

    def clip_means(self, results: list[metrics.TrackingResult], field: str) -> tuple[np.ndarray, np.ndarray]:
        """(clip indices, mean of `field` over each clip's segments): per-clip scores for the sampler."""
        values: dict[int, list[float]] = {}
        for seg, r in zip(self.segments, results, strict=True):
            values.setdefault(seg.clip, []).append(getattr(r, field))
        ids = np.array(sorted(values))
        return ids, np.array([np.mean(values[i]) for i in ids])


class Evaluator:
    """Builds environments and agents for one run and runs its suites."""

    def __init__(self, run: TrainedRun, agent_cls: type[Agent], settings: EvalSettings):
        self.run, self.agent_cls, self.settings = run, agent_cls, settings

    def _env(self, clips, worlds: int, steps: int) -> HumanoidEnv:
        s = self.settings
        return self.run.env(clips, worlds, episode_steps=steps, backend=s.backend, domain_rand=s.domain_rand,
                            noise=s.noise)

    def _agents(self, env: HumanoidEnv) -> dict[str, Agent | None]:
        """Policies by name; the default-pose baseline has no agent (its latents are the trained agent's)."""
        agents: dict[str, Agent | None] = {"trained": self.run.agent(self.agent_cls, env)}
        if self.settings.baselines:
            agents |= {"untrained": self.run.agent(self.agent_cls, env, trained=False), "default_pose": None}
        return agents

    @staticmethod
    def _policy(agent: Agent | None, env: HumanoidEnv) -> Policy:
        return default_pose_policy(env.spec.num_joints) if agent is None else agent_policy(agent)

    # ------------------------------------------------------------------ tracking
    def tracking(self, split: str) -> tuple[dict[str, Any], Recording]:
        """Results of every policy, and the trained policy's trajectories (for videos)."""
        s, run = self.settings, self.run
        episodes = TrackingEpisodes(run.clips(split), lambda worlds, steps, clips: self._env(clips, worlds, steps),
                                    control_hz=run.cfg.env.control_hz, segment_s=s.segment_s,
                                    max_segments=s.max_segments)
        agents = self._agents(episodes.env)
        trained_z = episodes.latents(agents["trained"], run.device)
        out: dict[str, Any] = {"split": split, "segments": len(episodes.segments), "steps": episodes.steps,
                               "policies": {}}
        for name, agent in agents.items():
            z = trained_z if agent is None or name == "trained" else episodes.latents(agent, run.device)
            results, rollout, err = episodes.score(self._policy(agent, episodes.env), z, run.device, s.fall)
            valid = torch.arange(episodes.steps)[None] < (episodes.lengths - 1)[:, None]
            out["policies"][name] = {
                "summary": metrics.aggregate_tracking(results), "episodes": [r.to_dict() for r in results],
                "error_over_time": (np.where(valid, err, 0).sum(0) / np.maximum(valid.sum(0).numpy(), 1)).tolist(),
                "seconds": rollout.seconds}
            if name == "trained":
                recording = Recording(episodes.labels["clips"], rollout.qpos, episodes.reference, episodes.lengths,
                                      torch.as_tensor(err))
        return out, recording

    # ------------------------------------------------------------------ goals
    def goal(self, goals: list[GoalPose]) -> tuple[dict[str, Any], Recording]:
        s, run = self.settings, self.run
        by_key = {(c.dataset, c.clip.name): c for c in run.library.clips}
        missing = [f"{g.dataset}/{g.clip}" for g in goals if (g.dataset, g.clip) not in by_key]
        if missing:
            raise EvalError(f"goal clips not in this run's motion data: {missing}; evaluate with the --data the "
                            "goals were picked from, or delete the goals file to pick new ones")
        clips = list({(g.dataset, g.clip): by_key[(g.dataset, g.clip)] for g in goals}.values())
        index = {(c.dataset, c.clip.name): i for i, c in enumerate(clips)}
        env = self._env(clips, len(goals), s.goal_steps)
        m = env.motions
        clip_ids = torch.tensor([index[(g.dataset, g.clip)] for g in goals], device=env.device)
        goal_flat = m.flat_index(clip_ids, torch.tensor([g.frame for g in goals], device=env.device))
        start = m.start[clip_ids]  # the reference's protocol: each goal's episode starts at its clip's frame 0
        goal_obs = {k: v.to(run.device) for k, v in env.reference_observations(goal_flat, still=True).items()}
        target = torch.tensor([g.joint_pos for g in goals])
        goal_height = torch.tensor([g.root_height for g in goals])
        goal_quat = torch.tensor([g.root_quat for g in goals])
        labels = [f"{g.clip}@{g.frame}" for g in goals]
        agents = self._agents(env)
        out: dict[str, Any] = {"goals": labels, "steps": s.goal_steps, "threshold": s.goal_threshold,
                               "policies": {}}
        trained_z = agents["trained"].infer_goal(goal_obs)
        for name, agent in agents.items():
            z = trained_z if agent is None or name == "trained" else agent.infer_goal(goal_obs)
            rollout = run_episodes(env, self._policy(agent, env), z, s.goal_steps, start_frames=start,
                                   device=run.device)
            results = metrics.goal_reaching(rollout.qpos[:, 1:, env.qpos_addr.cpu()], target,
                                            root=rollout.qpos[:, 1:, :3], goal_root_height=goal_height,
                                            standing_height=env.spec.standing_height, dt=env.dt,
                                            threshold=s.goal_threshold, labels=labels, criteria=s.fall,
                                            root_quat=rollout.qpos[:, 1:, 3:7], goal_root_quat=goal_quat)
            out["policies"][name] = {"summary": metrics.aggregate_goals(results),
                                     "episodes": [r.to_dict() for r in results], "seconds": rollout.seconds}
            if name == "trained":
                held = env.frame_qpos(goal_flat).cpu()[:, None].expand_as(rollout.qpos)
                recording = Recording(labels, rollout.qpos, held, torch.full((len(goals),), s.goal_steps + 1),
                                      torch.tensor([r.errors for r in results]))
        return out, recording

    # ------------------------------------------------------------------ rewards
    def reward(self) -> tuple[dict[str, Any], Recording | None]:
        """Each reward's latent is inferred from motion frames of the training clips (their task states and
        observations: the agent's B at s' weighted by r(s')), then every world starts at the default pose and
        holds its reward's latent for `reward_steps`; the score is the sum of the per-step reward."""
        s, run = self.settings, self.run
        specs = s.rewards or list(REWARDS)
        rewards = [load_reward(spec) for spec in specs]
        clips = run.clips("train")
        env = self._env(clips, len(rewards), s.reward_steps)
        frames = env.motions.root_pos.shape[0]
        gen = torch.Generator().manual_seed(run.cfg.train.seed)
        flat = torch.randperm(frames, generator=gen)[: s.reward_samples].to(env.device)
        state = TaskState.from_motion(env, flat)
        obs = {k: v.to(run.device) for k, v in env.reference_observations(flat).items()}
        agents = self._agents(env)
        out: dict[str, Any] = {"rewards": [n for n, _ in rewards], "steps": s.reward_steps,
                               "samples": int(flat.numel()), "policies": {}}

        def latents(agent: Agent) -> torch.Tensor:
            return torch.stack([agent.infer_reward(obs, evaluate_reward(fn, state, name=name).to(run.device))
                                for name, fn in rewards])

        try:
            trained_z = latents(agents["trained"])
        except UnsupportedTaskError as e:  # e.g. TeCH: no reward prompting
            return {"skipped": str(e)}, None

        def per_world(env: HumanoidEnv) -> torch.Tensor:
            now = TaskState.from_env(env)
            return torch.stack([evaluate_reward(fn, now, name=name)[i] for i, (name, fn) in enumerate(rewards)])

        for name, agent in agents.items():
            z = trained_z if agent is None or name == "trained" else latents(agent)
            rollout = run_episodes(env, self._policy(agent, env), z, s.reward_steps, device=run.device,
                                   record=per_world)
            returns = rollout.recorded.sum(1)
            posture = metrics.posture_metrics(rollout.qpos[:, 1:, :3], standing_height=env.spec.standing_height,
                                              dt=env.dt, criteria=s.fall, labels=out["rewards"])
            out["policies"][name] = {"returns": dict(zip(out["rewards"], returns.tolist(), strict=True)),
                                     "mean_return": float(returns.mean()),
                                     "posture": metrics.aggregate_posture(posture),
                                     "episodes": [r.to_dict() for r in posture], "seconds": rollout.seconds}
            if name == "trained":
                recording = Recording(out["rewards"], rollout.qpos, None,
                                      torch.full((len(rewards),), s.reward_steps + 1), rollout.recorded)
        return out, recording

