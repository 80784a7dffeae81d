"""Benchmark: training throughput of an agent through the real loop (simulation, replay, every update), the
eager float32 learner as the baseline and the fast paths measured in the same process, plus the numerics
check that the fast paths learn what the eager one learns.

  python benchmarks/train_throughput.py --algo fb --preset paper --num-envs 1024 --lafan DIR --out result.json \\
      [--backend mujoco|mujoco-warp] [--seconds 60] [--modes eager-fp32,graphs-fp32,graphs-bf16] [--set k=v]

Printed and written (JSON, with a profile table per mode next to it): env steps/s (the paper's FPS), gradient
steps/s, FLOPs per update (counted with torch's FLOP formulas on one eager update) and the achieved TFLOP/s,
the card's measured dense matmul peak (TF32 and BF16), peak GPU memory, and the memory of parameters,
optimizer state and replay. Modes: "eager-fp32" (train.cuda_graphs=false, float32), "graphs-fp32" (the step
replayed as a CUDA graph, float32), "graphs-bf16" (the graph with bfloat16 hidden layers),
"graphs-bf16-compiled" (the same with torch.compile'd networks inside the graph).

Under torchrun (`python -m torch.distributed.run --standalone --nproc-per-node N benchmarks/train_throughput.py
...`) every trainer joins the process group (NCCL on GPUs) and its gradients go through the bucketed, overlapped
all-reduce of data-parallel training; rank 0 writes the result. With one process this is world size 1 through
the same code path, and its eager-fp32 rate against a plain run's on the same card is the averager's cost.
CUDA graphs are single-process, so only the eager modes run there.

The numerics check: from one filled replay buffer and one initial agent state, the same seeded updates run
in the eager float32 learner and in each fast path; every loss is compared update by update, over the first 8
updates (reported beyond them: nondeterministic GPU reductions make even two eager runs drift apart slowly,
and that floor, a second eager run, is reported too). Tolerances: graphs-fp32 is the same arithmetic
(relative 1e-4); graphs-bf16 changes the hidden layers' rounding (relative 5e-2).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import time
from pathlib import Path

import torch
import yaml

from ufo_core.registry import get_registry
from ufo_core.train.config import resolve_run_config
from ufo_core.train.distributed.launch import join
from ufo_core.train.trainer import Trainer
from ufo_core.versions import simulator_line

MODES = {"eager-fp32": (False, "float32", False), "graphs-fp32": (True, "float32", False),
         "graphs-bf16": (True, "bfloat16", False), "graphs-bf16-compiled": (True, "bfloat16", True)}
TOLERANCE = {"eager-fp32": 1e-4, "graphs-fp32": 1e-4, "graphs-bf16": 5e-2, "graphs-bf16-compiled": 5e-2}
JUDGED = 8
LOSSES = ("fb_loss", "ortho_loss", "disc_loss", "critic_loss", "aux_critic_loss", "actor_loss", "te_loss")


def run_arguments(description: str | None, *, preset: str = "paper", num_envs: int = 1024,
                  backend: str = "mujoco-warp") -> argparse.ArgumentParser:
    """The options every learner benchmark builds its trainer from (`build`): algorithm, preset, worlds, motion
    data, simulator backend."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="fb")
    p.add_argument("--preset", default=preset)
    p.add_argument("--num-envs", type=int, default=num_envs)
    p.add_argument("--lafan", type=Path, required=True, help="LAFAN1 → G1 CSVs (../shared/data/motions/lafan1_g1)")
    p.add_argument("--backend", default=backend)
    return p


def main() -> None:
    p = run_arguments(__doc__)
    p.add_argument("--seconds", type=float, default=60.0, help="training wall time per mode")
    p.add_argument("--modes", default="eager-fp32,graphs-fp32,graphs-bf16")
    p.add_argument("--numerics-updates", type=int, default=24)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/ufo-throughput"))
    p.add_argument("--set", dest="sets", action="append", default=[])
    args = p.parse_args()
    modes = args.modes.split(",")
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        raise SystemExit(f"unknown modes {unknown}; choose from {sorted(MODES)}")
    args.dist = join() if "RANK" in os.environ else None
    if args.dist is not None and any(MODES[m][0] for m in modes):
        raise SystemExit("CUDA graphs are single-process: under torchrun, run --modes eager-fp32 (or without them)")

    result = {"what": f"{args.algo} {args.preset}, {args.num_envs} worlds on {args.backend}, LAFAN1 G1",
              "device": torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu",
              "torch": torch.__version__, "simulator": simulator_line(), "overrides": args.sets,
              "matmul_peak_tflops": matmul_peak(), "modes": {},
              "world_size": args.dist.world_size if args.dist else None,
              "process_group": torch.distributed.get_backend() if args.dist else None}
    print(json.dumps({k: result[k] for k in ("device", "torch", "matmul_peak_tflops")}), flush=True)
    main_rank = args.dist is None or args.dist.is_main
    save = lambda: main_rank and args.out.write_text(json.dumps(result, indent=2))  # noqa: E731  after every stage
    base = build(args, "eager-fp32", run_dir=args.run_dir / "numerics")
    fill_seed_phase(base)
    result["numerics"] = numerics(args, base, ["eager-fp32"] + [m for m in modes if m != "eager-fp32"])
    print(json.dumps({"numerics": {m: {k: v for k, v in r.items() if k not in ("per_update", "reference_losses",
                                                                            "fast_losses")}
                                   for m, r in result["numerics"].items()}}), flush=True)
    flops = result["flops_per_update"] = count_update_flops(base)
    save()
    del base
    for mode in modes:
        try:
            trainer = build(args, mode, run_dir=args.run_dir / mode)
            measured = measure(trainer, args.seconds)
            measured["achieved_tflops"] = round(flops * measured["updates_per_s"] / 1e12, 1)
            measured["profile"] = str(profile(trainer, args.out.with_name(f"{args.out.stem}_{mode}_profile.txt")))
            result["modes"][mode] = measured | memory(trainer)
            del trainer
        except Exception as exc:  # one failing mode must not lose the others' numbers
            result["modes"][mode] = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps({mode: result["modes"][mode]}), flush=True)
        save()
        if torch.cuda.is_available():
            torch.cuda.empty_cache()


def run_config(args, mode: str, *, env_steps: int):
    graphs, precision, compiled = MODES[mode]
    agent_cls = get_registry().agent(args.algo)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    manifest = args.run_dir / "lafan1.yaml"
    manifest.write_text(yaml.safe_dump({"robot": "g1", "control_hz": 50, "datasets": [
        {"name": "lafan1", "paths": [str(args.lafan.resolve())], "fps": 30, "format": "csv"}]}))
    sets = [f"env.backend={args.backend}", f"env.num_envs={args.num_envs}", "train.eval_every=0",
            "train.tensorboard=false", f"train.cuda_graphs={str(graphs).lower()}", f"train.precision={precision}",
            f"train.compile={str(compiled).lower()}",
            f"train.env_steps={env_steps}", *args.sets]
    cfg = resolve_run_config(algo=args.algo, robot="g1", preset=args.preset, presets=agent_cls.presets(),
                             agent_config=agent_cls.Config, data=str(manifest), sets=sets)
    return cfg, agent_cls


def build(args, mode: str, *, run_dir: Path, env_steps: int = 10**9) -> Trainer:
    cfg, agent_cls = run_config(args, mode, env_steps=env_steps)
    return Trainer(cfg, run_dir, agent_cls, dist=args.dist)


def matmul_peak() -> dict[str, float] | None:
    """Dense matmul TFLOP/s of this card: the best of 10 timed 8192³ products per precision."""
    if not torch.cuda.is_available():
        return None
    out = {}
    n = 8192
    for name, dtype, tf32 in (("tf32", torch.float32, True), ("bf16", torch.bfloat16, False)):
        torch.backends.cuda.matmul.allow_tf32 = tf32
        a, b = torch.randn(n, n, device="cuda", dtype=dtype), torch.randn(n, n, device="cuda", dtype=dtype)
        for _ in range(3):
            a @ b
        best = float("inf")
        for _ in range(10):
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            a @ b
            end.record()
            end.synchronize()
            best = min(best, start.elapsed_time(end) / 1e3)
        out[name] = round(2 * n**3 / best / 1e12, 1)
    torch.backends.cuda.matmul.allow_tf32 = True
    return out


def fill_seed_phase(trainer: Trainer) -> None:
    """Collect until the replay holds the seed phase (uniform random actions), without updating; TeCH's
    φ-only pretraining is skipped: the benchmark measures the RL update, the loop's steady state."""
    trainer.obs = {k: v.to(trainer.device) for k, v in trainer.env.reset().items()}
    while len(trainer.replay) < max(trainer.cfg.train.seed_steps, 4 * trainer.env.num_envs):
        trainer._collect(trainer._act())
    _force_rl(trainer.agent)


def _force_rl(agent) -> None:
    if hasattr(agent, "rl_started"):
        agent.rl_started = True


def count_update_flops(trainer: Trainer) -> float:
    """FLOPs of one eager update (forward, backward, every network), by torch's FLOP formulas. A dispatch mode of
    our own rather than FlopCounterMode, whose module tracker breaks the discriminator's autograd.grad."""
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils.flop_counter import flop_registry

    class Count(TorchDispatchMode):
        total = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            out = func(*args, **kwargs)
            formula = flop_registry.get(func._overloadpacket)
            if formula is not None:
                self.total += formula(*args, **kwargs, out_val=out)
            return out

    with Count() as counter:
        trainer.agent.update(trainer.replay)
    return float(counter.total)


def measure(trainer: Trainer, seconds: float) -> dict:
    """The trainer's own iteration (collect one vector step, then the preset's updates for it) for `seconds`,
    after the seed phase and two warm-up iterations (which record the CUDA graphs)."""
    fill_seed_phase(trainer)

    for _ in range(2):
        trainer.iterate()
    sync = torch.cuda.synchronize if torch.cuda.is_available() else (lambda: None)
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    sync()
    steps, updates, start = trainer.progress.env_steps, trainer.progress.updates, time.perf_counter()
    while time.perf_counter() - start < seconds:
        trainer.iterate()
    sync()
    wall = time.perf_counter() - start
    steps, updates = trainer.progress.env_steps - steps, trainer.progress.updates - updates
    return {"wall_s": round(wall, 1), "env_steps": steps, "updates": updates,
            "env_steps_per_s": round(steps / wall, 1), "updates_per_s": round(updates / wall, 2),
            "ms_per_update": round(1e3 * wall / max(updates, 1), 2),
            "gpu_max_allocated_gb": round(torch.cuda.max_memory_allocated() / 2**30, 2)
            if torch.cuda.is_available() else None}


def memory(trainer: Trainer) -> dict:
    nets = trainer.agent.nets
    trainable = sum(p.numel() for p in nets.parameters() if p.requires_grad)
    frozen = sum(p.numel() for p in nets.parameters() if not p.requires_grad)
    optimizer = sum(t.numel() * t.element_size() for o in trainer.agent.optimizers.optimizers.values()
                    for state in o.state.values() for t in state.values() if torch.is_tensor(t))
    return {"trainable_params": trainable, "target_params": frozen,
            "params_gb": round((trainable + frozen) * 4 / 2**30, 2), "optimizer_gb": round(optimizer / 2**30, 2),
            "replay_gb": round(trainer.replay.nbytes / 2**30, 2), "replay_transitions": trainer.replay.capacity}


def profile(trainer: Trainer, path: Path) -> Path:
    """torch.profiler over 4 updates (after the run's warm-up and capture): the kernels that take the time."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.cuda.is_available() else [])
    with torch_profile(activities=activities) as prof:
        for _ in range(4):
            trainer.agent.update(trainer.replay)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
    sort = "cuda_time_total" if torch.cuda.is_available() else "cpu_time_total"
    path.write_text(prof.key_averages().table(sort_by=sort, row_limit=30))
    return path


def numerics(args, base: Trainer, fast_modes: list[str]) -> dict:
    """Each fast path against the eager float32 learner: same replay, same initial state, same random streams.
    "eager-fp32" in `fast_modes` is a second eager run: the run-to-run floor of this GPU."""
    start_agent = copy.deepcopy(base.agent.state_dict())
    start_expert = copy.deepcopy(base.expert.state_dict()) if base.expert else None

    def losses(agent) -> list[dict[str, float]]:
        if base.expert:
            base.expert.load_state_dict(copy.deepcopy(start_expert))
        _force_rl(agent)
        out = []
        for _ in range(args.numerics_updates):
            metrics = agent.update(base.replay)
            out.append({k: float(v) for k, v in metrics.items() if k in LOSSES})
        return out

    reference = losses(base.agent)
    report = {}
    for mode in fast_modes:
        cfg, agent_cls = run_config(args, mode, env_steps=10**9)
        graphs, precision, compiled = MODES[mode]
        ctx = dataclasses.replace(base.ctx, cuda_graphs=graphs and torch.cuda.is_available(), compile=compiled,
                                  compute_dtype=torch.bfloat16 if precision == "bfloat16" else None)
        agent = agent_cls(agent_cls.Config.from_data(cfg.agent, source="agent"), ctx)
        agent.load_state_dict(copy.deepcopy(start_agent))
        fast = losses(agent)
        del agent
        rel_tol = TOLERANCE[mode]
        per_update = [{k: _rel(r[k], f[k]) for k in r} for r, f in zip(reference, fast, strict=True)]
        judged = per_update[:JUDGED]
        worst = max((v for row in judged for v in row.values()), default=0.0)
        report[mode] = {"tolerance": rel_tol, "judged_updates": len(judged), "max_rel_diff": round(worst, 6),
                        "max_rel_diff_all": round(max((v for row in per_update for v in row.values()), default=0.0), 6),
                        "passed": worst <= rel_tol, "per_update": per_update,
                        "reference_losses": reference, "fast_losses": fast}
    base.agent.load_state_dict(copy.deepcopy(start_agent))
    return report


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-6)


if __name__ == "__main__":
    main()
