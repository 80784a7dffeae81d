"""Benchmark: environment steps/s of HumanoidEnv (physics + observations + auxiliary terms + resets) for G1,
next to the raw backend step (physics only) on the same worlds, in the same run.

The environment runs with everything a training run has: domain randomisation, observation noise, the
synthetic default motions for resets and 30 % lying-down starts; episodes are shortened so resets happen
inside the measurement. Usage:
  python benchmarks/env_throughput.py --backend mujoco-warp --worlds 1024 4096 8192 --out env.json
  python benchmarks/env_throughput.py --backend mujoco --worlds 64 256          # CPU
  python benchmarks/env_throughput.py --backend mujoco-warp --worlds 1024 4096 8192 --colliders fitted capsules
`--colliders` takes one or more collider styles of the training model (EnvConfig.colliders); each is
measured in turn and every row records its style.
On a machine without the Menagerie package, point UFO_G1_MJCF at the stripped model from
`ufo robot simplify g1`.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.library import MotionLibrary
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel
from ufo_core.sim.factory import make_backend
from ufo_core.sim.model_builder import build_sim_model
from ufo_core.versions import simulator_line


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(robot: RobotModel, library: MotionLibrary, sim, backend_kind: str, worlds: int, steps: int,
            colliders: str = "fitted", threads: int | None = None) -> dict:
    cfg = EnvConfig(num_envs=worlds, backend=backend_kind, episode_s=2.0, colliders=colliders, threads=threads)
    env = HumanoidEnv(robot, cfg, library, sim=sim)
    env.reset()
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = [0.3 * torch.randn(worlds, robot.spec.num_joints, generator=gen, device=env.device) for _ in range(8)]
    for i in range(10):  # warm-up: compilation, graph capture, allocator
        env.step(actions[i % 8])
    _sync(env.device)
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(actions[i % 8])
    _sync(env.device)
    env_s = time.perf_counter() - t0
    raw = make_backend(sim, worlds, backend_kind, threads=threads)
    state = env.backend.state()  # same states as the env, so both simulate the same contacts
    raw.set_state(torch.arange(worlds, device=env.device), state.qpos.clone(), state.qvel.clone())
    target = env.default_pos.expand(worlds, -1).contiguous()
    for _ in range(10):
        raw.step(target, env.decimation)
    _sync(env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        raw.step(target, env.decimation)
    _sync(env.device)
    raw_s = time.perf_counter() - t0
    physics = worlds * steps * env.decimation / raw_s
    return {"colliders": colliders, "worlds": worlds, "backend": type(env.backend).__name__,
            "env_steps_per_s": worlds * steps / env_s,
            "raw_physics_steps_per_s": physics, "raw_control_steps_per_s": physics / env.decimation,
            "env_over_raw_control": (worlds * steps / env_s) / (physics / env.decimation)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--worlds", type=int, nargs="+", default=[64])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--colliders", nargs="+", choices=["fitted", "capsules"], default=["fitted"],
                        help="collider styles of the training model, each measured in turn")
    parser.add_argument("--threads", type=int, default=None, help="CPU backend threads (default: all cores)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    robot = RobotModel.load(get_registry().robot("g1"))
    library = MotionLibrary.synthetic(robot)
    device = torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"
    rows = []
    for style in args.colliders:
        sim = build_sim_model(robot, colliders=style)
        for w in args.worlds:  # each row printed as it lands, so a run cut short by a time limit still reports
            rows.append(measure(robot, library, sim, args.backend, w, args.steps, style, args.threads))
            print(rows[-1], flush=True)
    print(f"device: {device}; {simulator_line()}")
    print("| colliders | worlds | backend | env steps/s | raw physics steps/s | env / (raw / decimation) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['colliders']} | {r['worlds']} | {r['backend']} | {r['env_steps_per_s']:,.0f} "
              f"| {r['raw_physics_steps_per_s']:,.0f} | {r['env_over_raw_control']:.2f} |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"device": device, "simulator": simulator_line(), "colliders": args.colliders,
                       "threads": args.threads, "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
