"""A trained run opened for evaluation or export: its config, checkpoint, robot, motions, and agents built on an
environment of its robot (the checkpoint's weights, or a fresh initialisation as the untrained baseline).

Opening a run reads its config and compiles its robot; the motion library is built only when a caller asks for
motions (`library`), since for a run on the embedded default that means solving its motions by inverse
kinematics: `ufo export` needs the agent and the observation layout only (`layout_env`, no simulation model
built). An agent with the checkpoint's weights is built without initialising the weights the load overwrites
(`ufo_core.nn.skip_init`)."""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import torch
import yaml

from ufo_core.compose import load_motions, load_robot, resolve_device
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import UfoError
from ufo_core.eval.episodes import eval_env_config
from ufo_core.export.layout import EnvLayout
from ufo_core.motion.library import LibraryClip, MotionLibrary, import_file
from ufo_core.nn import skip_init
from ufo_core.protocols import Agent, AgentContext, ExpertWindows
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel
from ufo_core.train.checkpoint import load_part, resolve_checkpoint
from ufo_core.train.config import RunConfig
from ufo_core.train.expert import ExpertMotions

SPLITS = ("train", "test")


class EvalError(UfoError):
    """An evaluation request that cannot be served (no such split, clip or frame, unsupported task)."""


class NoExpertWindows:
    """The expert windows of an agent rebuilt on an environment without motions (`layout_env`): it is exported,
    never trained, so it never draws them; one that tried would get this error, not a wrong batch."""

    MESSAGE = "this agent was rebuilt without motion data (for export), so it has no expert windows to draw"

    def windows(self, n: int, length: int) -> dict[str, torch.Tensor]:
        """Refuse: there are no motions to draw from."""
        raise EvalError(self.MESSAGE)

    def transitions(self, windows: int, seq_length: int, keys) -> tuple[dict[str, torch.Tensor],
                                                                        dict[str, torch.Tensor]]:
        """Refuse: there are no motions to draw from."""
        raise EvalError(self.MESSAGE)


@dataclass
class TrainedRun:
    cfg: RunConfig
    checkpoint: Path
    step: int  # environment steps the checkpoint was trained for
    robot: RobotModel
    device: torch.device
    data: str | None  # the manifest whose motions `library` loads (None: the robot's embedded default)

    @classmethod
    def open(cls, run: Path, *, data: str | None = None, device: str = "auto") -> TrainedRun:
        """`run`: a run folder (its latest checkpoint) or a checkpoint folder; `data`: a manifest whose clips to
        evaluate on instead of the run's own."""
        checkpoint = resolve_checkpoint(run)
        cfg = RunConfig.from_data(yaml.safe_load((checkpoint / "config.yaml").read_text()),
                                  source=str(checkpoint / "config.yaml"))
        trainer = load_part(checkpoint, "trainer", "cpu")
        return cls(cfg=cfg, checkpoint=checkpoint, step=int(trainer["env_steps"]), robot=load_robot(cfg.robot),
                   device=resolve_device(device), data=data if data is not None else cfg.data)

    @cached_property
    def library(self) -> MotionLibrary:
        """The motions evaluation scores, loaded on first use."""
        return load_motions(self.robot, self.data, self.cfg.env.control_hz, robot_name=self.cfg.robot)

    def motion_file_library(self, path: Path, *, fps: float | None = None) -> MotionLibrary:
        """The clips of one motion file (any registered format; `fps` for files that do not give their frame
        rate), validated and at the control rate, as a test split: what `ufo prompt --motion` tracks."""
        if not path.is_file():
            raise EvalError(f"--motion {path}: no such file")
        if fps is not None and not fps > 0:
            raise EvalError(f"--fps {fps}: a frame rate must be positive")
        source = get_registry().motion_source_for(path, "auto")
        hz = self.cfg.env.control_hz
        digest, key, imported = import_file(path, self.robot, source=source, fps=fps, control_hz=hz, cache=None)
        clips = [LibraryClip(dataset="prompt", split="test", file=str(path), sha256=digest, cache_key=key, data=c)
                 for c in imported]
        return MotionLibrary(self.robot, hz, clips, {})

    def clips(self, split: str) -> list[LibraryClip]:
        """The clips of a split ("train", "test" or "all"); an empty split is an error naming the splits there."""
        clips = self.library.clips if split == "all" else self.library.split(split)
        if not clips:
            have = sorted({c.split for c in self.library.clips})
            raise EvalError(f"no clips in split '{split}' of this run's motion data (splits there: {have}); "
                            "pass --split with one of those, or --data with a manifest that has a test split")
        return clips

    def env(self, clips: list[LibraryClip], num_worlds: int, *, episode_steps: int, backend: str = "auto",
            domain_rand: bool = False, noise: bool = False) -> HumanoidEnv:
        """An evaluation environment over `clips` (see `eval_env_config`)."""
        cfg = eval_env_config(self.cfg.env, num_worlds=num_worlds, episode_steps=episode_steps, backend=backend,
                              seed=self.cfg.train.seed, domain_rand=domain_rand, noise=noise)
        return HumanoidEnv(self.robot, cfg, self.library, clips=clips)

    def layout_env(self) -> EnvLayout:
        """The run's robot and settings for one CPU world without motions, as a layout: what export needs (the
        observation layout, the robot, the control and physics rates), with no motion library and no
        simulation model (whose collider fit alone costs seconds)."""
        cfg = eval_env_config(self.cfg.env, num_worlds=1, episode_steps=1, backend="mujoco",
                              seed=self.cfg.train.seed, domain_rand=False, noise=False)
        return EnvLayout(self.robot, cfg)

    def agent(self, agent_cls: type[Agent], env: HumanoidEnv | EnvLayout, *, trained: bool = True) -> Agent:
        """The run's agent on `env` with the checkpoint's weights, or (trained=False) freshly initialised with
        the run's seed: the untrained baseline. On an environment without motions (`layout_env`) the agent has
        no expert windows to draw. It is built to act, never to learn (no optimizers: `AgentContext.learns`),
        and the trained agent's networks without an initialisation (`skip_init`): the checkpoint overwrites
        every weight, and a missing one fails the load."""
        expert: ExpertWindows = (NoExpertWindows() if env.motions is None else
                                 ExpertMotions(env, seed=self.cfg.train.seed + 1, device=self.device))
        ctx = AgentContext(obs_dims=env.observation_dims, action_dim=env.spec.num_joints,
                           aux_names=tuple(env.aux_names), device=self.device, seed=self.cfg.train.seed,
                           expert=expert, learns=False)
        with torch.random.fork_rng(devices=[]), skip_init() if trained else nullcontext():
            torch.manual_seed(self.cfg.train.seed)  # as the trainer does: the untrained agent is the run's start
            agent = agent_cls(agent_cls.Config.from_data(self.cfg.agent, source="agent"), ctx)
        if trained:
            agent.load_state_dict(load_part(self.checkpoint, "agent", "cpu"))
        return agent
