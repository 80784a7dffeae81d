"""Benchmark: an agent (FB, TeCH, any registered one) trained end to end on LAFAN1 G1 through the real trainer,
environment and backend; records the whole loop's env steps/s (the paper's FPS: collection plus updates at
the preset's update ratio), updates/s and peak PyTorch GPU memory, with the card's name. The run folder is
a normal run (checkpoint, metrics), so `ufo eval` can score it afterwards.

  python benchmarks/train_run.py --algo fb --lafan DIR --preset paper --env-steps 163840 --out results.json \\
      [--test-data DIR] [--seconds S] [--set train.gpu_memory_gb=24] [--run-dir DIR]

DIR holds the LAFAN1 → G1 CSVs (30 fps; ../shared/data/motions/lafan1_g1); `--test-data` adds g1_moves (60 fps
CSVs) as a held-out test split; `--seconds` stops at the first log row after that much wall time. Rates are
taken over the rows after the seed phase (the first row after it, which includes warm-up, is left out).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch
import yaml

from ufo_core.registry import get_registry
from ufo_core.train.config import resolve_run_config
from ufo_core.train.trainer import Trainer
from ufo_core.versions import simulator_line


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="fb")
    p.add_argument("--lafan", type=Path, required=True)
    p.add_argument("--test-data", type=Path, default=None)
    p.add_argument("--seconds", type=float, default=None)
    p.add_argument("--preset", default="paper")
    p.add_argument("--env-steps", type=int, default=163_840)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/ufo-train-bench"))
    p.add_argument("--set", dest="sets", action="append", default=[])
    args = p.parse_args()

    args.run_dir.mkdir(parents=True, exist_ok=True)
    manifest = args.run_dir / "lafan1.yaml"
    datasets = [{"name": "lafan1", "paths": [str(args.lafan.resolve())], "fps": 30, "format": "csv"}]
    if args.test_data:
        datasets.append({"name": "g1_moves", "paths": [f"{args.test_data.resolve()}/*/*.csv"], "fps": 60,
                         "format": "csv", "split": "test"})
    manifest.write_text(yaml.safe_dump({"robot": "g1", "control_hz": 50, "datasets": datasets}))
    agent_cls = get_registry().agent(args.algo)
    sets = ["train.log_every=10240", f"train.checkpoint_every={args.env_steps}", "train.checkpoint_buffer=false",
            "env.backend=auto", *([f"train.max_seconds={args.seconds}"] if args.seconds else []), *args.sets]
    cfg = resolve_run_config(algo=args.algo, robot="g1", preset=args.preset, presets=agent_cls.presets(),
                             agent_config=agent_cls.Config, data=str(manifest),
                             sets=[*sets, f"train.env_steps={args.env_steps}"])
    start = time.perf_counter()
    trainer = Trainer(cfg, args.run_dir, agent_cls)
    build_s = time.perf_counter() - start
    params = sum(p.numel() for p in trainer.agent.nets.parameters() if p.requires_grad)
    frozen = sum(p.numel() for p in trainer.agent.nets.parameters() if not p.requires_grad)

    def show(row):
        print(json.dumps({k: round(v, 4) for k, v in row.items()}), flush=True)

    rows = trainer.run(on_row=show)
    total_s = time.perf_counter() - start
    learning = [r for r in rows if r["updates"] > 0][1:]  # the first row with updates includes warm-up
    device = torch.cuda.get_device_name() if torch.cuda.is_available() else platform.processor() or "cpu"
    result = {
        "what": f"{args.algo} {args.preset} preset, LAFAN1 G1, {cfg.env.num_envs} worlds, "
                f"{cfg.train.num_updates} updates per {cfg.train.update_every} transitions",
        "device": device, "backend": type(trainer.env.backend).__name__, "torch": torch.__version__,
        "simulator": simulator_line(), "trainable_params": params, "target_params": frozen,
        "env_steps": trainer.progress.env_steps, "updates": trainer.progress.updates,
        "build_s": round(build_s, 1), "total_s": round(total_s, 1),
        "env_steps_per_s": _mean(learning, "time/env_steps_per_s"),
        "updates_per_s": _mean(learning, "time/updates_per_s"),
        "seed_phase_env_steps_per_s": _mean([r for r in rows if r["updates"] == 0][1:], "time/env_steps_per_s"),
        "gpu_max_allocated_gb": max((r.get("time/gpu_max_allocated_gb", 0.0) for r in rows), default=None),
        "gpu_memory_cap_gb": cfg.train.gpu_memory_gb,
        "overrides": args.sets, "rows": rows,
    }
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2))


def _mean(rows, key):
    values = [r[key] for r in rows if key in r]
    return round(sum(values) / len(values), 2) if values else None


if __name__ == "__main__":
    main()
