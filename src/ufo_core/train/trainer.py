"""The off-policy trainer: collect with the vector environment, store in replay, update the agent, log and
checkpoint. It knows the Agent protocol and nothing about any algorithm.

One iteration steps every world once with the agent's rollout latents (uniform random actions during the
seed phase), stores the transitions, and runs `num_updates` gradient steps for every `update_every`
transitions collected (so the update-to-data ratio is independent of the number of worlds). Metrics are
kept as device tensors and synced once per log row. A checkpoint holds everything the next iteration
depends on, so a resumed seeded CPU run continues exactly like an uninterrupted one.

Under torchrun every rank runs this loop with its own worlds, replay and seeds (`ufo_core.train.distributed`
says what crosses ranks). Step counts are global (the sum over ranks): `env_steps`, `log_every`,
`checkpoint_every`, `eval_every`; per rank: `seed_steps`, `update_every` (each rank runs `num_updates` steps
per `update_every` of its own transitions) and `buffer_size`. Rank 0 logs, evaluates and commits checkpoints.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

from ufo_core.compose import build_env, resolve_device
from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.errors import ConfigError, UfoError, shorten
from ufo_core.protocols import Agent, AgentContext
from ufo_core.train.checkpoint import load_part, resolve_checkpoint, save_checkpoint
from ufo_core.train.config import RunConfig
from ufo_core.train.distributed import DistributedError
from ufo_core.train.distributed.group import Distributed
from ufo_core.train.distributed.priorities import priorities_from_rank0
from ufo_core.train.distributed.rank_parts import prune_rank_parts, rank_folder, save_rank_part
from ufo_core.train.distributed.replicas import Replicas
from ufo_core.train.expert import ExpertMotions
from ufo_core.train.replay import ReplayBuffer
from ufo_core.train.run_log import STEP, RunLog, plot_learning_curves, read_metrics, write_run_report

#: Share of the replay capacity kept for the final observations of terminated transitions, when the environment
#: terminates episodes (env.fall_height_fraction); a quarter holds them unless most episodes end in a fall.
TERMINAL_FRACTION = 0.25
#: what a run folder holds once a run has written to it
RUN_MARKERS = ("config.yaml", "metrics.csv", "checkpoints")
#: every name a run, its evaluation and its export write at the top of a run folder (nonfinite*.json too)
RUN_OUTPUTS = (*RUN_MARKERS, "tensorboard", "wandb", "report.md", "learning_curves.png", "eval", "export")


def check_new_run_folder(run_dir: Path, held: list[str] | None = None, *, force: bool = False) -> None:
    """Refuse to start a run in a folder that holds one: two runs' checkpoints, metrics and events would
    interleave, and `latest` would point at whichever wrote last. `held`: what was found there, when another
    process looked (several ranks); by default this one looks.

    Any other non-empty folder is refused too, unless `force`: it is the user's, and a run writes
    `report.md` or `learning_curves.png` wherever it is pointed. Even with `force`, a folder holding a name
    a run writes is refused, so a run never overwrites a file it did not write."""
    held = [n for n in RUN_MARKERS if (run_dir / n).exists()] if held is None else held
    if held:
        raise ConfigError(f"{run_dir} already holds a run ({', '.join(held)}): continue it with `ufo train "
                          f"--resume {run_dir}`, or give a new --out (or delete this folder)", field="--out")
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is a file, not a folder: give a new --out", field="--out")
    present = sorted(p.name for p in run_dir.iterdir()) if run_dir.is_dir() else []
    if present and not force:
        raise ConfigError(f"{run_dir} is not empty and holds no ufo run ({shorten(present, 200)}): give a new or "
                          "empty --out, or add --force to write the run beside these files (it never overwrites "
                          "one)", field="--out")
    clash = [n for n in present if n in RUN_OUTPUTS or n.startswith("nonfinite")]
    if clash:
        raise ConfigError(f"{run_dir} holds {', '.join(clash)}, which the run would write over and which ufo did "
                          "not write: move them away, or give another --out", field="--out")


class NonFiniteError(UfoError):
    """A metric or parameter became NaN/inf; the run stops before the bad state reaches a checkpoint."""


NO_UPDATE = "this run makes no update"


class ScheduleWarning(UserWarning):
    """A run whose schedule cannot train what it seems to (no update at all, or a warm-up phase of the agent
    that outlasts the run)."""


def planned_updates(cfg: RunConfig, world_size: int = 1) -> int:
    """Gradient steps a fresh run makes: `num_updates` per round, one round each time a rank's transition
    count crosses a multiple of `update_every` after `seed_steps` (the loop's arithmetic, whole vector steps)."""
    t, vector = cfg.train, cfg.env.num_envs * world_size
    per_rank = -(-t.env_steps // vector) * cfg.env.num_envs  # the loop stops after the step that reaches the total
    if per_rank <= t.seed_steps:
        return 0
    return t.num_updates * max(0, per_rank // t.update_every - t.seed_steps // t.update_every)


def schedule_warnings(cfg: RunConfig, agent_cls: type[Agent], world_size: int = 1) -> list[str]:
    """What a fresh run of `cfg` will not do although its length suggests it: no gradient step at all (the
    whole run inside the random-action seed phase, or `num_updates` 0), or a warm-up phase of the agent longer
    than the run. The phases come from the optional Agent classmethod `warmup_phases(cfg) -> {description:
    transitions}` (e.g. TeCH's TE-only pretraining): the agent's policy learns only once replay holds that many
    transitions, counted per rank like `seed_steps`."""
    t = cfg.train
    out = []
    vector = cfg.env.num_envs * world_size
    per_rank = -(-t.env_steps // vector) * cfg.env.num_envs
    ranks = f" per rank ({world_size} ranks)" if world_size > 1 else ""
    if planned_updates(cfg, world_size) == 0:
        why = ("train.num_updates is 0" if t.num_updates == 0 else
               f"its {per_rank:,} env steps{ranks} end within the random-action seed phase (train.seed_steps "
               f"{t.seed_steps:,}, updates every {t.update_every:,})")
        first = (t.seed_steps // t.update_every + 1) * t.update_every * world_size
        out.append(f"{NO_UPDATE}: {why}, so its checkpoint is the untrained policy; raise --env-steps to at "
                   f"least {first:,} or lower train.seed_steps")
    agent_cfg = agent_cls.Config.from_data(cfg.agent, source="agent")
    for name, steps in agent_cls.warmup_phases(agent_cfg).items():
        if steps > per_rank:
            out.append(f"{name} lasts until replay holds {steps:,} transitions{ranks}, longer than this run's "
                       f"{per_rank:,}: the policy never gets past it; raise --env-steps or shorten the phase")
    return out


#: worlds one process simulates at most: 64x the paper's 1024, below where per-world buffers exhaust memory
MAX_NUM_ENVS = 1 << 16


def check_sizes(cfg: RunConfig, device: torch.device) -> None:
    """Refuse sizes that cannot be allocated, before minutes of set-up end in an out-of-memory traceback: more
    worlds than `MAX_NUM_ENVS`, or a replay buffer (`train.buffer_gb`) larger than the training device's
    memory (the GPU's, or the machine's RAM on a CPU)."""
    if cfg.env.num_envs > MAX_NUM_ENVS:
        raise ConfigError(f"{cfg.env.num_envs:,} worlds is more than one process simulates ({MAX_NUM_ENVS:,}); "
                          "lower --num-envs, or spread the worlds over ranks (--nproc)", field="env.num_envs")
    if cfg.train.buffer_gb is not None:
        if device.type == "cuda":
            total, where = torch.cuda.get_device_properties(device).total_memory, f"the GPU {device}"
        else:
            total, where = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine's RAM"
        if cfg.train.buffer_gb * 2**30 > total:
            raise ConfigError(f"a {cfg.train.buffer_gb:g} GiB replay buffer does not fit {where} "
                              f"({total / 2**30:.1f} GiB): lower train.buffer_gb", field="train.buffer_gb")


@dataclass
class Progress:
    env_steps: int = 0
    updates: int = 0


@dataclass
class _Acting:
    """A vector step between acting and simulating: what was observed, the latents and actions (on the
    learner's device), the actions on the simulator's device, and the event their copy there completes at."""

    obs: dict[str, torch.Tensor]
    z: torch.Tensor
    action: torch.Tensor
    sim_action: torch.Tensor
    ready: torch.cuda.Event | None


class Trainer:
    def __init__(self, cfg: RunConfig, run_dir: Path, agent_cls: type[Agent], *, env: HumanoidEnv | None = None,
                 dist: Distributed | None = None):
        """`dist`: this process's rank (default: a single process, which trains exactly as without one)."""
        self.cfg = cfg
        self.run_dir = run_dir
        self.dist = dist = dist or Distributed()
        t = cfg.train
        seed = dist.rank_seed(t.seed)
        self.device = dist.device or resolve_device(t.device)
        check_sizes(cfg, self.device)
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = t.tf32
            torch.backends.cudnn.allow_tf32 = t.tf32
            if t.gpu_memory_gb is not None:
                total = torch.cuda.get_device_properties(self.device).total_memory
                index = self.device.index if self.device.index is not None else torch.cuda.current_device()
                torch.cuda.set_per_process_memory_fraction(min(1.0, t.gpu_memory_gb * 2**30 / total), index)
        if t.torch_threads is not None:
            torch.set_num_threads(t.torch_threads)
        torch.manual_seed(seed)
        self.env = env or build_env(cfg.robot, cfg.data, EnvConfig.from_data({**cfg.env.model_dump(), "seed": seed}))
        if dist.group and self.env.device.type == "cuda" and self.env.device != self.device:
            raise DistributedError(f"rank {dist.rank} trains on {self.device} but its worlds run on {self.env.device}")
        self.expert = (ExpertMotions(self.env, seed=seed + 1, device=self.device)
                       if self.env.motions is not None else None)
        self.aux_names = tuple(self.env.aux_names)
        self.ctx = AgentContext(obs_dims=self.env.observation_dims, action_dim=self.env.spec.num_joints,
                                aux_names=self.aux_names, device=self.device, seed=seed, expert=self.expert,
                                cuda_graphs=t.cuda_graphs and self.device.type == "cuda" and not dist.group,
                                compute_dtype=torch.bfloat16 if t.precision == "bfloat16" else None,
                                compile=t.compile)
        self.agent = agent_cls(agent_cls.Config.from_data(cfg.agent, source="agent"), self.ctx)
        self.replicas = Replicas(self.agent, dist)
        self.replicas.broadcast()  # every rank starts from rank 0's networks
        dtype = torch.bfloat16 if t.buffer_dtype == "bfloat16" else torch.float32
        # terminations (env.fall_height_fraction) are learnt from their final observations, kept beside the
        # trajectories; without terminations nothing is set aside
        terminal = TERMINAL_FRACTION if self.env.cfg.fall_height_fraction is not None else 0.0
        by_bytes = t.buffer_gb is not None
        self.replay = ReplayBuffer(None if by_bytes else t.buffer_size, self.env.num_envs, self.device, dtype=dtype,
                                   max_bytes=int(t.buffer_gb * 2**30) if by_bytes else None,
                                   terminal_fraction=terminal)
        self.generator = torch.Generator(device=self.device).manual_seed(seed + 2)
        self.progress = Progress()
        self.obs: dict[str, torch.Tensor] | None = None
        self._sums: dict[str, torch.Tensor] = {}
        self._counts: dict[str, int] = {}
        self._finite: torch.Tensor | None = None  # whether every update since the last row had finite metrics
        self.tracking_eval = None  # built at the first evaluation
        for message in schedule_warnings(cfg, agent_cls, dist.world_size) if dist.is_main else ():
            warnings.warn(message, ScheduleWarning, stacklevel=2)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"env_steps": self.progress.env_steps, "updates": self.progress.updates,
                "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
                "env": self.env.state_dict(), "expert": self.expert.state_dict() if self.expert else None,
                "obs": self.obs, "world_size": self.dist.world_size}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.progress = Progress(int(state["env_steps"]), int(state["updates"]))
        self.generator.set_state(state["generator"].cpu())
        torch.set_rng_state(state["torch_rng"].cpu())
        if state["cuda_rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda_rng"]])
        self.env.load_state_dict(state["env"])
        if self.expert and state["expert"] is not None:
            self.expert.load_state_dict(state["expert"])
        self.obs = {k: v.to(self.device) for k, v in state["obs"].items()}

    def save(self) -> Path:
        t, dist = self.cfg.train, self.dist
        parts = {"agent": self.agent.state_dict(), "trainer": self.state_dict()}
        if t.checkpoint_buffer:
            parts["replay"] = self.replay.state_dict()
        if not dist.group:
            return save_checkpoint(self.run_dir, self.progress.env_steps, parts, config_yaml(self.cfg),
                                   keep=t.keep_checkpoints)
        # Ranks > 0 write their own part (agent's own state, trainer, replay) before rank 0 commits.
        self.replicas.check()
        if not dist.is_main:
            parts["agent"] = self.replicas.private(parts["agent"])
            save_rank_part(self.run_dir, self.progress.env_steps, dist.rank, parts)
        dist.barrier()
        final = None
        if dist.is_main:
            final = save_checkpoint(self.run_dir, self.progress.env_steps, parts, config_yaml(self.cfg),
                                    keep=t.keep_checkpoints)
            prune_rank_parts(self.run_dir)
        return Path(dist.broadcast_object(final))

    def restore(self, checkpoint: Path) -> bool:
        """Load a checkpoint; returns whether the replay buffer came with it (else the resume is approximate).

        Several ranks, same world size as saved: each rank gets its own state back, exactly. Another world
        size: the agent and rank 0's trainer state are restored, ranks > 0 keep their fresh worlds and their
        own fresh random streams, and no rank restores replay (so all refill it alike)."""
        checkpoint = resolve_checkpoint(checkpoint)
        dist = self.dist
        # Agent and trainer state load on the CPU and are copied in: optimizers keep their step counters there.
        agent, trainer = load_part(checkpoint, "agent", "cpu"), load_part(checkpoint, "trainer", "cpu")
        same_world = int(trainer.get("world_size", 1)) == dist.world_size
        own = checkpoint if dist.is_main else rank_folder(checkpoint, dist.rank)
        if dist.is_main or same_world:
            if not dist.is_main:
                if not (own / "trainer.json").is_file():
                    raise DistributedError(f"{checkpoint} was saved by {dist.world_size} ranks but has no part "
                                           f"for rank {dist.rank} ({own})")
                agent, trainer = agent | load_part(own, "agent", "cpu"), load_part(own, "trainer", "cpu")
            self.agent.load_state_dict(agent)
            self.load_state_dict(trainer)
        else:
            fresh = _clone(self.agent.state_dict())
            self.agent.load_state_dict(agent)
            private = self.replicas.private(self.agent.state_dict())
            self.agent.load_state_dict(agent | {k: fresh[k] for k in private})
            self.progress = Progress(int(trainer["env_steps"]), int(trainer["updates"]))
        exact = dist.all_true(same_world and (own / "replay.json").is_file())
        if exact:
            self.replay.load_state_dict(load_part(own, "replay", self.device))
        self.replicas.broadcast()
        return exact

    # ------------------------------------------------------------------ loop
    def run(self, *, on_row=None, on_step: Callable[[int, int], None] | None = None) -> list[dict[str, float]]:
        """Train until `train.env_steps`; returns the metric rows written by this call. `on_step(env_steps,
        updates)` follows every vector step (a progress bar)."""
        t, env, dev, main = self.cfg.train, self.env, self.device, self.dist.is_main
        held = [n for n in RUN_MARKERS if (self.run_dir / n).exists()]
        if self.dist.any_true(main and self.obs is None and bool(held)):  # rank 0 decides, all ranks raise
            check_new_run_folder(self.run_dir, held or ["as rank 0 found"])
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log = None
        if main:
            self.cfg.dump(self.run_dir / "config.yaml")
            log = RunLog(self.run_dir, tensorboard=t.tensorboard,
                         wandb_project=t.wandb_project if t.wandb else None,
                         resume_step=self.progress.env_steps if self.obs is not None else None,
                         config=self.cfg.model_dump(mode="json"))
        written: list[dict[str, float]] = []
        # the wall-clock budget counts the step-0 evaluation; the throughput of the first row does not
        deadline = None if t.max_seconds is None else time.perf_counter() + t.max_seconds
        try:
            if self.obs is None:  # a fresh run (a resumed one has its observations, and its step-0 row, already)
                if t.eval_every and env.motions is not None:
                    # the untrained policy (and the default pose) before the first step: a baseline on the
                    # learning curves, and priorities for the sampler from the first reset on, as the reference does
                    row = {STEP: 0.0, "updates": 0.0} | self._evaluate(default_pose=True)
                    if log is not None:
                        log.write(row)
                    written.append(row)
                    if on_row:
                        on_row(row)
                self.obs = {k: v.to(dev) for k, v in env.reset().items()}
            clock, last_steps, last_updates = time.perf_counter(), self.progress.env_steps, self.progress.updates
            while self.progress.env_steps < t.env_steps:
                before, after = self.iterate()
                if on_step:
                    on_step(after, self.progress.updates)
                # The budget is checked after every vector step (one scalar collective when several ranks
                # train), so a run stops within one iteration of it, with a last row and a checkpoint.
                out_of_time = deadline is not None and self.dist.any_true(time.perf_counter() > deadline)
                if _crossed(before, after, t.log_every) or after >= t.env_steps or out_of_time:
                    self._check_finite()  # before the row is logged and before any checkpoint
                    now = time.perf_counter()
                    row = self._row(now - clock, after - last_steps, self.progress.updates - last_updates)
                    if t.eval_every and _crossed(last_steps, after, t.eval_every) and env.motions is not None:
                        row |= self._evaluate()  # not counted in the throughput of the next row
                    clock, last_steps, last_updates = time.perf_counter(), after, self.progress.updates
                    if log is not None:
                        log.write(row)
                    written.append(row)
                    if on_row:
                        on_row(row)
                    if _crossed(before, after, t.checkpoint_every) or after >= t.env_steps or out_of_time:
                        self.save()
                        if log is not None:
                            plot_learning_curves(log.path, self.run_dir / "learning_curves.png")
                    if out_of_time:
                        break
        finally:
            if log is not None:
                log.close()
        if main:
            self._report()
        return written

    def _evaluate(self, *, default_pose: bool = False) -> dict[str, float]:
        from ufo_core.train.tracking_eval import TrainingEval

        if not self.dist.is_main:  # rank 0 evaluates; every rank samples clips by its priorities
            self.env.sampler.priorities = priorities_from_rank0(self.dist, self.env.sampler.priorities)
            return {}
        # the evaluation leaves training's random streams as they were, whenever its environment is built (a
        # resumed run builds it at its first evaluation, an uninterrupted one at step 0)
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            if self.tracking_eval is None:
                self.tracking_eval = TrainingEval(self.env, self.cfg.train, self.device)
            row = self.tracking_eval(self.agent, default_pose=default_pose)
        priorities_from_rank0(self.dist, self.env.sampler.priorities)
        return row

    def _report(self) -> None:
        cfg, env = self.cfg, self.env
        facts = {"algorithm": f"{cfg.algo} (preset {cfg.preset})", "robot": cfg.robot,
                 "data": cfg.data or "embedded synthetic motions",
                 "worlds": f"{env.num_envs} on {type(env.backend).__name__} ({env.device})",
                 "training device": str(self.device) + (f" ({torch.cuda.get_device_name(self.device)})"
                                                        if self.device.type == "cuda" else ""),
                 "progress": f"{self.progress.env_steps:,} env steps, {self.progress.updates:,} updates",
                 "checkpoint": f"checkpoints/{(self.run_dir / 'checkpoints' / 'latest').read_text().strip()}"
                 if (self.run_dir / "checkpoints" / "latest").exists() else "none"}
        rows = read_metrics(self.run_dir / "metrics.csv") if (self.run_dir / "metrics.csv").exists() else []
        notes = [w for w in schedule_warnings(cfg, type(self.agent), self.dist.world_size)
                 if not w.startswith(NO_UPDATE)]
        if self.progress.updates == 0:
            why = ("train.num_updates is 0" if cfg.train.num_updates == 0 else
                   f"{self.progress.env_steps:,} env steps ended within the random-action seed phase "
                   f"(train.seed_steps {cfg.train.seed_steps:,})")
            notes.insert(0, f"{NO_UPDATE}: {why}, so the checkpoint is the untrained policy")
        write_run_report(self.run_dir, title=f"{cfg.algo} on {cfg.robot}", facts=facts, rows=rows,
                         preset=cfg.preset, notes=notes)

    def iterate(self) -> tuple[int, int]:
        """One vector step and the gradient steps it is due; returns the env-step count before and after.

        With `train.overlap_collection` the order is act, enqueue the updates, simulate, store: the action's
        copy to the simulator is started before the updates are launched, so waiting for it does not wait for
        them, and a CPU simulator steps while the GPU learns (on one device nothing changes but the order)."""
        before = self.progress.env_steps
        after = before + self.env.num_envs * self.dist.world_size
        acting = self._act()
        if self.cfg.train.overlap_collection:
            self._update(before, after, pending=self.env.num_envs)
            self._collect(acting)
        else:
            self._collect(acting)
            self._update(before, after)
        return before, after

    def _act(self) -> _Acting:
        """This vector step's latents and actions, with the actions' copy to the simulator's device started."""
        env, dev, t = self.env, self.device, self.cfg.train
        z = self.agent.rollout_latents(self.obs, env.episode_step.to(dev))
        if self.progress.env_steps < t.seed_steps:
            action = 2 * torch.rand(env.num_envs, env.spec.num_joints, generator=self.generator, device=dev) - 1
        else:
            with torch.no_grad():
                action = self.agent.act(self.obs, z, deterministic=False)
        if env.device == dev:
            return _Acting(self.obs, z, action, action, None)
        copied = action.to(env.device, non_blocking=True)  # pinned host memory when it leaves a GPU
        ready = None
        if dev.type == "cuda":
            ready = torch.cuda.Event()
            ready.record()
        return _Acting(self.obs, z, action, copied, ready)

    def _collect(self, acting: _Acting) -> None:
        """Step the worlds with `acting`'s actions and store the transitions."""
        env, dev = self.env, self.device
        obs, z, action = acting.obs, acting.z, acting.action
        if acting.ready is not None:
            acting.ready.synchronize()  # the copy only, not the updates launched after it
        res = env.step(acting.sim_action)
        done = (res.terminated | res.truncated).to(dev)
        step = {f"obs/{k}": v for k, v in obs.items()}
        step |= {"action": action, "z": z, "terminated": res.terminated.to(dev)}
        step |= {f"aux/{k}": v.to(dev) for k, v in res.aux.items()}
        final = None
        if self.replay.terminal_fraction and res.final_observation is not None:
            fell = res.terminated[res.terminated | res.truncated]  # among the rows of final_observation
            final = {f"obs/{k}": v[fell].to(dev) for k, v in res.final_observation.items()}
        self.replay.add(step, done, final=final)
        for k, v in res.aux.items():
            self._accumulate(f"rollout/{k}", v.mean().to(dev))
        state = env.backend.state()
        self._accumulate("rollout/root_height", state.qpos[:, 2].mean().to(dev))
        # the share of joints outside their soft limits (the aux terms' centre ± 0.95 of the half range): how
        # much of the policy's motion sits at the limits, comparable with the reference's side-by-side logs
        dof_pos, limits = state.qpos[:, env.qpos_addr], env.aux_indices
        beyond = (dof_pos < limits.soft_lower) | (dof_pos > limits.soft_upper)
        self._accumulate("rollout/joints_beyond_soft_limits", beyond.float().mean().to(dev))
        self.obs = {k: v.to(dev) for k, v in res.obs.items()}
        self.progress.env_steps += env.num_envs * self.dist.world_size

    def _update(self, before: int, after: int, *, pending: int = 0) -> None:
        """The gradient steps due for the vector step from `before` to `after` env steps; `pending`: that step's
        transitions not yet stored (overlapped collection), counted as if they were."""
        t = self.cfg.train
        before, after = before // self.dist.world_size, after // self.dist.world_size  # this rank's transitions
        stored = len(self.replay) + pending
        # A resume without the replay buffer collects (with the policy) until replay holds seed_steps again.
        if after <= t.seed_steps or stored <= min(t.seed_steps, self.replay.capacity // 2) \
                or t.num_updates == 0:
            return
        rounds = after // t.update_every - max(before, t.seed_steps) // t.update_every
        if rounds <= 0:
            return
        for _ in range(rounds * t.num_updates):
            metrics = self.replicas.update(self.replay)
            self.progress.updates += 1
            for k, v in metrics.items():
                self._accumulate(f"train/{k}", v.detach())
        if metrics:  # checked at the next row (`_check_finite`): reading the flag here would wait for the GPU
            finite = torch.isfinite(torch.stack([v.float() for v in metrics.values()])).all()
            self._finite = finite if self._finite is None else self._finite & finite

    def _accumulate(self, key: str, value: torch.Tensor) -> None:
        self._sums[key] = self._sums[key] + value if key in self._sums else value.clone()
        self._counts[key] = self._counts.get(key, 0) + 1

    def _row(self, seconds: float, steps: int, updates: int) -> dict[str, float]:
        row = {STEP: float(self.progress.env_steps), "updates": float(self.progress.updates)}
        if self.dist.group:  # the mean over ranks, one collective
            keys = sorted(self._sums)
            sums = torch.stack([self._sums[k].double() for k in keys]) if keys else torch.zeros(0)
            self.dist.mean_([sums])
            self._sums = dict(zip(keys, sums, strict=True))
        row |= {k: float(v) / self._counts[k] for k, v in self._sums.items()}
        row |= {"time/env_steps_per_s": steps / max(seconds, 1e-9), "time/updates_per_s": updates / max(seconds, 1e-9)}
        if self.device.type == "cuda":
            row["time/gpu_max_allocated_gb"] = torch.cuda.max_memory_allocated(self.device) / 2**30
        self._sums, self._counts = {}, {}
        return row

    def _check_finite(self) -> None:
        """Stop the run if an update since the last row produced a non-finite metric. Checked once per row
        rather than per update: the flag lives on the device, and reading it after every update would make the
        host wait for the GPU once per iteration. Rows and checkpoints come after this check, so neither ever
        holds a blown-up state; at most one row's worth of updates is wasted."""
        finite, self._finite = self._finite, None
        if not self.dist.all_true(finite is None or bool(finite)):
            self._fail_nonfinite()

    def _fail_nonfinite(self) -> None:
        # the row's running sums hold every metric of every update since the last row
        bad_metrics = [k.removeprefix("train/") for k, v in self._sums.items()
                       if k.startswith("train/") and not bool(torch.isfinite(v).all())]
        bad_tensors = []
        for name, tensor in _tensors(self.agent.state_dict()):
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                bad_tensors.append(name)
        report = {"env_steps": self.progress.env_steps, "updates": self.progress.updates,
                  "non_finite_metrics": bad_metrics, "non_finite_tensors": bad_tensors[:50]}
        path = self.run_dir / ("nonfinite.json" if self.dist.is_main else f"nonfinite_rank{self.dist.rank}.json")
        path.write_text(json.dumps(report, indent=2))
        raise NonFiniteError(
            f"non-finite values by update {self.progress.updates} (env step {self.progress.env_steps}): metrics "
            f"{bad_metrics}, tensors {bad_tensors[:5]}{' ...' if len(bad_tensors) > 5 else ''}. Nothing was "
            f"checkpointed from this state; report: {path}. Lower the learning rates or set train.seed to retry.")


def _clone(tree: Any) -> Any:
    """A copy of a state tree whose tensors no later load can overwrite."""
    if isinstance(tree, torch.Tensor):
        return tree.clone()
    if isinstance(tree, dict):
        return {k: _clone(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(_clone(v) for v in tree)
    return tree


def _crossed(before: int, after: int, every: int) -> bool:
    return after // every > before // every


def _tensors(tree: Any, prefix: str = ""):
    if isinstance(tree, torch.Tensor):
        yield prefix, tree
    elif isinstance(tree, dict):
        for k, v in tree.items():
            yield from _tensors(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(tree, list | tuple):
        for i, v in enumerate(tree):
            yield from _tensors(v, f"{prefix}.{i}")


def config_yaml(cfg: RunConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
