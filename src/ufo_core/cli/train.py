"""`ufo train`: resolve a run config, train, and leave a run folder (docs/training.md describes it)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly
from ufo_core.errors import ConfigError
from ufo_core.progress import print_row, progress_bar


@friendly
def train(
    algo: str = typer.Option(None, "--algo", help="Registered agent (see `ufo plugins`; default: the --config "
                                                   "file's, else fb)."),
    robot: str = typer.Option(None, "--robot", help="Registered robot (default: the --config file's, else g1)."),
    preset: str = typer.Option(None, "--preset", help="Agent preset: tiny | 24gb | paper (default: tiny on a CPU, "
                                                      "paper with CUDA)."),
    data: Path = typer.Option(None, "--data", help="Data manifest (default: the robot's embedded synthetic motions)."),
    backend: str = typer.Option(None, "--backend", help="auto | mujoco | mujoco-warp"),
    num_envs: int = typer.Option(None, "--num-envs", help="Parallel worlds."),
    env_steps: int = typer.Option(None, "--env-steps", help="Transitions to collect in total (with --resume: "
                                                           "the new total)."),
    seed: int = typer.Option(None, "--seed"),
    out: Path = typer.Option(None, "--out", help="Run folder (default: runs/<algo>-<robot>-<time>); new or empty, "
                                                 "unless --force."),
    force: bool = typer.Option(False, "--force", help="Write the run into a non-empty --out that is not a run, "
                                                      "beside its files (never over one: a folder holding a name "
                                                      "the run writes is still refused)."),
    resume: Path = typer.Option(None, "--resume", help="Continue the run in this folder from its latest checkpoint."),
    config: Path = typer.Option(None, "--config", help="Run config YAML/JSON (e.g. a run's config.yaml)."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value: key.path=value (repeatable; with "
                                                      "--resume, only how long and how it trains)."),
    nproc: int = typer.Option(None, "--nproc", min=1, help="Data-parallel processes on this host, one per GPU "
                                                            "(gloo on the CPU), launched with torchrun; see "
                                                            "docs/distributed.md for several hosts."),
) -> None:
    """Train a latent-conditioned humanoid policy and write a run folder (config, metrics, TensorBoard,
    checkpoints, learning curves)."""
    import os
    import warnings

    import torch
    from rich.markup import escape

    from ufo_core.registry import get_registry
    from ufo_core.train.config import RESUMABLE_TRAIN_KEYS, load_config_file, resolve_run_config
    from ufo_core.train.distributed.launch import join, launch_local
    from ufo_core.train.run_log import STEP
    from ufo_core.train.trainer import ScheduleWarning, Trainer, check_new_run_folder, schedule_warnings

    if resume is not None:
        fixed = {"--algo": algo, "--robot": robot, "--preset": preset, "--data": data, "--backend": backend,
                 "--num-envs": num_envs, "--seed": seed, "--config": config, "--out": out,
                 "--force": force or None}
        given = [k for k, v in fixed.items() if v is not None]
        resumable = [f"train.{k}" for k in RESUMABLE_TRAIN_KEYS]
        given += [f"--set {s}" for s in set_ if s.split("=", 1)[0].strip() not in resumable]
        if given:
            raise ConfigError(f"--resume continues {resume} as its config.yaml says, so {', '.join(given)} would "
                              f"not apply: drop them (--env-steps may change, and --set {', '.join(resumable)}), "
                              f"or start a new run with `ufo train --config {resume / 'config.yaml'} ...`",
                              field=given[0])
    else:
        named = load_config_file(config) if config is not None else {}
        algo, robot = algo or named.get("algo", "fb"), robot or named.get("robot", "g1")
        preset = preset or named.get("preset") or ("paper" if torch.cuda.is_available() else "tiny")
        out = out or Path("runs") / f"{algo}-{robot}-{time.strftime('%Y%m%d-%H%M%S')}"
        if "RANK" not in os.environ:  # ranks leave it to the trainer: rank 0 may have begun writing
            check_new_run_folder(out, force=force)  # before the launch and the minutes of set-up

    if nproc is not None and "RANK" not in os.environ:  # the launcher: torchrun starts the ranks with our args
        options = {"--algo": algo, "--robot": robot, "--preset": preset, "--data": data, "--backend": backend,
                   "--num-envs": num_envs, "--env-steps": env_steps, "--seed": seed, "--resume": resume,
                   "--config": config}
        argv = [x for k, v in options.items() if v is not None for x in (k, str(v))]
        argv += [x for s in set_ for x in ("--set", s)]
        argv += [] if resume is not None else ["--out", str(out)]
        raise typer.Exit(launch_local(nproc, ["train", *argv], run_dir=resume or out))

    if resume is not None:
        cfg = resumed_config(resume, sets=set_, env_steps=env_steps)
        run_dir = resume
    else:
        agent_cls = get_registry().agent(algo)
        flags = {"env.backend": backend, "env.num_envs": num_envs, "train.env_steps": env_steps, "train.seed": seed}
        cfg = resolve_run_config(algo=algo, robot=robot, preset=preset, presets=agent_cls.presets(),
                                 agent_config=agent_cls.Config, data=str(data.resolve()) if data else None,
                                 config_file=config, sets=set_, flags=flags)
        run_dir = out
    dist = join(cfg.train.device, timeout_s=cfg.train.dist_timeout_s)
    run_dir = Path(dist.broadcast_object(str(run_dir)))  # rank 0's, also when each rank named its own
    agent_cls = get_registry().agent(cfg.algo)
    say = console.print if dist.is_main else (lambda *a, **kw: None)
    ranks = f" × {dist.world_size} ranks" if dist.group else ""
    say(f"[bold]{cfg.algo}[/] on [bold]{cfg.robot}[/], preset {cfg.preset}: {cfg.env.num_envs} worlds{ranks}, "
        f"{cfg.train.env_steps:,} env steps → {run_dir}")
    for message in schedule_warnings(cfg, agent_cls, dist.world_size):
        say(f"[yellow]warning: {escape(message)}[/]")
    with warnings.catch_warnings():  # said above, before the set-up
        warnings.simplefilter("ignore", ScheduleWarning)
        trainer = Trainer(cfg, run_dir, agent_cls, dist=dist)
    if resume is not None:
        exact = trainer.restore(run_dir)
        say(f"resumed at env step {trainer.progress.env_steps:,}" + (
            "" if exact else " [yellow]without the replay buffer (train.checkpoint_buffer was off, or the world "
                             "size changed): the resumed run refills replay and is not identical to an "
                             "uninterrupted one[/]"))

    headline = agent_cls.headline_metrics

    def show(row: dict[str, float]) -> None:
        if "eval/fall_rate" in row:  # the training-time evaluation (the untrained policy at step 0)
            print_row(f"{int(row[STEP]):>10,} steps  eval: falls {100 * row['eval/fall_rate']:.0f} %, time to "
                      f"fall {row.get('eval/time_to_fall_s', float('nan')):.2f} s, upright "
                      f"{100 * row.get('eval/upright_share', float('nan')):.0f} %, MAE {row['eval/mae']:.3f} rad")
        if "time/env_steps_per_s" not in row:
            return
        keys = [f"train/{k}" for k in headline if f"train/{k}" in row] or [k for k in row if k.startswith("train/")][:4]
        losses = "  ".join(f"{k.split('/', 1)[1]} {row[k]:.3g}" for k in keys)
        print_row(f"{int(row[STEP]):>10,} steps  {row['time/env_steps_per_s']:8.0f} steps/s  "
                  f"{int(row['updates']):>7,} updates  {losses}")

    if dist.is_main:
        with _training_bar(trainer) as on_step:
            trainer.run(on_row=show, on_step=on_step)
    else:
        trainer.run()
    dist.barrier()  # the other ranks wait for rank 0's report, so that no rank tears down while another works
    dist.close()
    say(f"done: {run_dir}/metrics.csv, {run_dir}/learning_curves.png, checkpoints in {run_dir}/checkpoints")


@contextmanager
def _training_bar(trainer) -> Iterator[Callable[[int, int], None]]:
    """A bar of env steps against the run's total, with its ETA and the learner's updates/s; yields the
    trainer's `on_step`."""
    first = trainer.progress.updates
    seen = {"steps": trainer.progress.env_steps, "updates": first}
    clock = time.monotonic()

    def rate() -> str:
        return f"{(seen['updates'] - first) / max(time.monotonic() - clock, 1e-9):.1f} updates/s"

    with progress_bar("training", trainer.cfg.train.env_steps, unit="env steps", completed=seen["steps"],
                      rate=rate) as advance:
        def on_step(steps: int, updates: int) -> None:
            done, seen["steps"], seen["updates"] = steps - seen["steps"], steps, updates
            advance(done)

        yield on_step


def resumed_config(run: Path, *, sets: list[str], env_steps: int | None):
    """The run's own config with `--set train.*` and `--env-steps` applied (the only parts a resume may
    change: how long and how it trains, not what), validated like a fresh one, and refused when its latest
    checkpoint has already reached that total (told from its counters, before the minutes of set-up)."""
    from ufo_core.train.checkpoint import load_part, resolve_checkpoint
    from ufo_core.train.config import RunConfig, deep_merge, parse_override

    if not (run / "config.yaml").is_file():
        raise ConfigError(f"{run} is not a run folder: it has no config.yaml (`ufo train --out` writes one)",
                          field="--resume")
    data = RunConfig.load(run / "config.yaml").model_dump(mode="json")
    for text in sets:
        data = deep_merge(data, parse_override(text))
    if env_steps is not None:
        data["train"]["env_steps"] = env_steps
    cfg = RunConfig.from_data(data, source=run / "config.yaml")
    reached = int(load_part(resolve_checkpoint(run), "trainer", "cpu")["env_steps"])
    if reached >= cfg.train.env_steps:
        raise ConfigError(f"{run} is already at env step {reached:,}, the total it trains to "
                          f"({cfg.train.env_steps:,}): give a larger --env-steps to continue it", field="--env-steps")
    return cfg
