"""Benchmark: does TeCH's latent distance follow temporal distance on G1? The four combinations of latent
geometry (`sphere`, the reference's, vs `free`, TLDR's) and pseudo-goals (`in_batch` vs `future`).

Each variant trains φ alone (TE-only phase for the whole run) through the real trainer on G1 rollouts in
MuJoCo (CPU), then is scored on LAFAN1 G1 motion frames it never saw: for frames t and t + k of the same
clip (k = 1 .. K), d_k = ||φ(s_{t+k}) − φ(s_t)||. Reported: Spearman's ρ between d and k over all pairs, the
mean d_k at a few k, and d_50 / d_5 (≈ 1 when distances saturate, ≈ 10 when they grow linearly).

  python benchmarks/tech_geometry.py --lafan ../shared/data/motions/lafan1_g1 --env-steps 16384 --out r.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from scipy.stats import spearmanr

from ufo_core.nn import concat
from ufo_core.registry import get_registry
from ufo_core.train.config import resolve_run_config
from ufo_core.train.trainer import Trainer

VARIANTS = [("sphere", "in_batch"), ("sphere", "future"), ("free", "in_batch"), ("free", "future")]
HORIZON = 100
REPORT_K = (1, 5, 10, 25, 50, 100)


def distances(trainer: Trainer, clips: int, starts: int, rng: np.random.Generator) -> np.ndarray:
    """(pairs, HORIZON) d_k for `starts` random start frames in each of the first `clips` training clips."""
    env, agent = trainer.env, trainer.agent
    m = env.motions
    rows = []
    for c in range(min(clips, m.length.numel())):
        n = int(m.length[c])
        if n <= HORIZON + 1:
            continue
        for t in rng.integers(0, n - HORIZON - 1, size=starts):
            flat = m.start[c] + torch.arange(t, t + HORIZON + 1)
            obs = agent.nets.normalizer(env.reference_observations(flat))
            with torch.no_grad():
                phi = agent.nets.goal_encoder(concat(obs, agent.phi_keys))
            rows.append((phi[1:] - phi[0]).norm(dim=-1).numpy())
    return np.stack(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lafan", type=Path, required=True)
    p.add_argument("--env-steps", type=int, default=16_384)
    p.add_argument("--clips", type=int, default=8)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/ufo-tech-geometry"))
    args = p.parse_args()
    torch.set_num_threads(1)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    files = sorted(args.lafan.glob("*.csv"))[: args.clips]
    manifest = args.run_dir / "lafan1.yaml"
    manifest.write_text(yaml.safe_dump({"robot": "g1", "control_hz": 50, "datasets": [
        {"name": "lafan1", "paths": [str(f.resolve()) for f in files], "fps": 30, "format": "csv"}]}))
    agent_cls = get_registry().agent("tech")
    results = []
    for geometry, goals in VARIANTS:
        sets = [f"agent.latent_geometry={geometry}", f"agent.pseudo_goals={goals}", "env.backend=mujoco",
                f"train.env_steps={args.env_steps}", f"train.buffer_size={args.env_steps}",
                f"agent.te_pretrain_env_steps={args.env_steps}", "train.tensorboard=false", "train.eval_every=0",
                f"train.checkpoint_every={args.env_steps}", "train.log_every=1024"]
        cfg = resolve_run_config(algo="tech", robot="g1", preset="tiny", presets=agent_cls.presets(),
                                 agent_config=agent_cls.Config, data=str(manifest), sets=sets)
        start = time.perf_counter()
        trainer = Trainer(cfg, args.run_dir / f"{geometry}-{goals}", agent_cls)
        rows = trainer.run()
        d = distances(trainer, args.clips, starts=16, rng=np.random.default_rng(0))
        k = np.broadcast_to(np.arange(1, HORIZON + 1), d.shape)
        rho = float(spearmanr(k.ravel(), d.ravel()).statistic)
        mean = d.mean(0)
        results.append({"latent_geometry": geometry, "pseudo_goals": goals, "spearman": round(rho, 4),
                        "mean_distance": {str(j): round(float(mean[j - 1]), 4) for j in REPORT_K},
                        "d50_over_d5": round(float(mean[49] / mean[4]), 3), "pairs": int(d.shape[0]),
                        "updates": trainer.progress.updates, "seconds": round(time.perf_counter() - start, 1),
                        "final_te_loss": rows[-1].get("train/te_loss")})
        print(json.dumps(results[-1]), flush=True)
    out = {"what": f"TeCH φ after TE-only training on G1 rollouts ({args.env_steps} env steps, tiny preset), "
                   f"scored on {args.clips} LAFAN1 G1 clips", "machine": platform.processor() or platform.machine(),
           "torch": torch.__version__, "results": results}
    args.out.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
