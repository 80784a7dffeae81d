"""Benchmark: how the G1 training simulation behaves next to the reference's (issue 21), on the CPU.

Four measurements, all through the project's own API (RobotModel, build_sim_model, HumanoidEnv and its
MujocoCpuBackend, MotionLibrary), so that they measure what training simulates:

  (a) open-loop survival. START_COUNT reference-state starts spread over CLIP_COUNT LAFAN1 G1 clips (clips
      and start frames drawn with --seed from the sorted clip names; frames leave room for the horizon).
      Every world is set to its clip frame (root pose and velocity, joint positions and velocities, through
      `HumanoidEnv.reset_to`); then, at each 50 Hz control step, the clip's next frame's joint positions
      are held as the PD targets for the 4 physics substeps (`env.backend.step`; the targets bypass the
      action space, so nothing is clipped). A world has fallen at the first control step where its root
      height is below the clip's own root height at that step minus --margin (0.25 m): a relative criterion,
      so that clips that lie on the floor (fallAndGetUp) are judged against their own height. The absolute
      one (root below --fall-fraction, 0.5, of the standing height, 0.785 m) is reported beside it. Times
      are capped at --horizon (5 s); "survived" is the share of worlds that never fell. It runs twice: with
      the training domain randomisation of the model (torso COM, link masses, friction: EnvConfig's
      defaults) and with none; pushes and the default-pose offset are off in both, since they would move
      the targets or the robot away from the clip.
      Beside it, the share of joint torque samples (before the fall) that push along the joint's motion
      harder than the reference's DC motor could, τ_max·(1 − |v|/v_max), by more than 5 % of τ_max.
  (b) self-penetration: for each collider style (EnvConfig.colliders) the training model is posed at every
      frame of every clip in --lafan (50 Hz, as the library imports them) and a frame counts when any contact
      between two robot geoms is deeper than PENETRATION_M (1 cm). The body pairs that the model excludes
      (its default-pose overlaps, `SimModel.excluded_pairs`) do not collide, as in training. With
      --reference-mjcf, the reference's G1 MJCF (read from where it lies; never copied here) is measured the
      same way, with its own geoms and contact exclusions.
  (c) CPU physics steps/s: one MjData stepped by `mujoco.mj_step` in a loop (one thread), and the env's
      batched path (`MujocoCpuBackend`, `mujoco.batch`) at START_COUNT worlds on 1 and on --threads threads,
      both on the clip starts of (a) with their targets. Best of --repeats runs (the machine is shared).
  (d) random actions: the same starts, then 100 control steps of uniform random actions mapped to PD targets
      as `HumanoidEnv.step` does (no DR): the share of torque samples beyond that envelope, and of joint
      speeds above the velocity limit. Clip tracking rarely meets the envelope; a policy exploring does.

The model facts that the issue is about (foot geom priority and friction, contact dimensions, actuator
model and the effective foot-floor friction) are recorded in the JSON next to the numbers.

Usage (repo root, ../shared beside it):
  .venv/bin/python benchmarks/env_parity.py --out parity.json [--label before]
  .venv/bin/python benchmarks/env_parity.py --reference-mjcf /tmp/ref/g1_29dof.xml --out parity.json
Motion imports go to the user cache (UFO_CACHE_DIR) and are reused by later runs.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import statistics
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import torch

from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import LibraryClip, MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel
from ufo_core.robot.simplify import COLLIDER_STYLES
from ufo_core.sim.cpu import MujocoCpuBackend
from ufo_core.sim.model_builder import SimModel, build_sim_model, foot_bodies
from ufo_core.versions import simulator_line

ROOT = Path(__file__).resolve().parents[1]
LAFAN = ROOT.parent / "shared" / "data" / "motions" / "lafan1_g1"
START_COUNT, CLIP_COUNT = 64, 8
PENETRATION_M = 0.01
THROUGHPUT_CONTROL_STEPS = 50
RANDOM_STEPS = 100
ENVELOPE_TOL = 0.05


# ---------------------------------------------------------------------- set-up
def load_library(robot: RobotModel, lafan: Path) -> MotionLibrary:
    manifest = Manifest(robot=robot.spec.name, datasets=[DatasetEntry(name="lafan1", paths=[str(lafan)], fps=30.0)])
    return MotionLibrary.from_manifest(manifest, ROOT, robot, cache=MotionCache())


def choose_starts(clips: list[LibraryClip], horizon: int, seed: int) -> tuple[list[LibraryClip], np.ndarray,
                                                                               np.ndarray]:
    """CLIP_COUNT clips (by sorted name) and START_COUNT (clip index, frame) starts, START_COUNT / CLIP_COUNT
    per clip, each with `horizon` + 1 frames after it."""
    rng = np.random.default_rng(seed)
    ordered = sorted(clips, key=lambda c: c.clip.name)
    long_enough = [c for c in ordered if c.clip.num_frames > horizon + 1]
    chosen = [long_enough[i] for i in sorted(rng.choice(len(long_enough), CLIP_COUNT, replace=False))]
    per = START_COUNT // CLIP_COUNT
    clip_ids = np.repeat(np.arange(CLIP_COUNT), per)
    frames = np.concatenate([rng.integers(0, c.clip.num_frames - horizon - 1, per) for c in chosen])
    return chosen, clip_ids, frames


def build_kwargs(args: argparse.Namespace) -> dict:
    """Keyword arguments of build_sim_model for the options this version of it has (e.g. `actuator`)."""
    accepted = inspect.signature(build_sim_model).parameters
    return {k: v for k, v in (("actuator", args.actuator),) if v is not None and k in accepted}


def env_config(args: argparse.Namespace, *, randomize: bool) -> EnvConfig:
    dr = (DomainRandomization(push=False, default_pose_offset=False) if randomize else DomainRandomization.off())
    kw = {"colliders": args.colliders} if args.colliders else {}
    return EnvConfig(num_envs=START_COUNT, backend="mujoco", threads=args.threads,
                     noise=ObservationNoise(enabled=False), domain_rand=dr, lie_down_prob=0.0, seed=args.seed, **kw)


# ---------------------------------------------------------------------- DC-motor envelope
def limits(robot: RobotModel) -> tuple[torch.Tensor, torch.Tensor]:
    return (torch.as_tensor(robot.spec.effort_limit, dtype=torch.float32),
            torch.as_tensor(robot.spec.velocity_limit, dtype=torch.float32))


def beyond_dc_envelope(tau: torch.Tensor, v: torch.Tensor, effort: torch.Tensor, vmax: torch.Tensor) -> torch.Tensor:
    """Joint torques that push along the joint's motion (velocity `v` at the instant the torque was computed)
    harder than the reference's DC motor could at that speed, τ_max·(1 − |v|/v_max), by more than
    ENVELOPE_TOL × τ_max."""
    bound = effort * (1.0 - v.abs() / vmax)
    return (tau * v > 0) & (tau.abs() > bound + ENVELOPE_TOL * effort)


def hold(env: HumanoidEnv, target: torch.Tensor, effort: torch.Tensor, vmax: torch.Tensor) -> torch.Tensor:
    """One control step holding `target`, one physics substep at a time (the same physics as
    `backend.step(target, decimation)`), so that each substep's torque meets the velocity it was computed
    at: (N, joints) counts of substeps whose torque lies beyond the DC-motor envelope."""
    count = torch.zeros(env.num_envs, effort.numel(), dtype=torch.long)
    for _ in range(env.decimation):
        v = env.backend.state().qvel[:, env.dof_addr].clone()
        env.backend.step(target, 1)
        count += beyond_dc_envelope(env.backend.state().actuator_force, v, effort, vmax)
    return count


def random_action_torques(robot: RobotModel, library: MotionLibrary, chosen: list[LibraryClip], start: torch.Tensor,
                          args: argparse.Namespace) -> dict:
    """(d) From the clip starts, RANDOM_STEPS control steps of uniform random actions turned into PD targets as
    `HumanoidEnv.step` does (no DR): how often a torque lies beyond the DC-motor envelope, and joint speeds."""
    cfg = env_config(args, randomize=False)
    sim = build_sim_model(robot, physics_hz=cfg.physics_hz, colliders=cfg.colliders, **build_kwargs(args))
    env = HumanoidEnv(robot, cfg, library, sim=sim, clips=chosen)
    env.reset_to(torch.arange(START_COUNT), start)
    effort, vmax = limits(robot)
    gen = torch.Generator().manual_seed(args.seed)
    beyond = 0
    speed = []
    for _ in range(RANDOM_STEPS):
        action = torch.rand(START_COUNT, robot.spec.num_joints, generator=gen) * 2 - 1
        # HumanoidEnv.step's targets (default pose + offset + scale × clipped action), held substep by substep
        target = env.default_pos + env.pose_offset + env.action_scale * action * robot.spec.action.clip
        beyond += int(hold(env, target, effort, vmax).sum())
        speed.append((env.backend.state().qvel[:, env.dof_addr].abs() / vmax).flatten())
    speed = torch.cat(speed)
    return {"beyond_share": beyond / (speed.numel() * env.decimation),
            "speed_over_limit_share": float((speed > 1).float().mean()), "speed_p99": float(speed.quantile(0.99))}


# ---------------------------------------------------------------------- (a) survival
def open_loop_survival(robot: RobotModel, library: MotionLibrary, chosen: list[LibraryClip], clip_ids: np.ndarray,
                       frames: np.ndarray, args: argparse.Namespace, *, randomize: bool) -> dict:
    cfg = env_config(args, randomize=randomize)
    sim = build_sim_model(robot, physics_hz=cfg.physics_hz, colliders=cfg.colliders, **build_kwargs(args))
    env = HumanoidEnv(robot, cfg, library, sim=sim, clips=chosen)
    m = env.motions
    start = m.flat_index(torch.as_tensor(clip_ids), torch.as_tensor(frames))
    ids = torch.arange(START_COUNT)
    env.reset_to(ids, start)
    horizon = round(args.horizon * cfg.control_hz)
    fall_rel = torch.full((START_COUNT,), horizon, dtype=torch.long)
    fall_abs = fall_rel.clone()
    floor_abs = args.fall_fraction * robot.spec.standing_height
    effort, vmax = limits(robot)
    at_limit = samples = 0
    for t in range(1, horizon + 1):
        up = (fall_rel == horizon)[:, None]
        at_limit += int((hold(env, m.joint_pos[start + t], effort, vmax) & up).sum())
        samples += int(up.sum()) * effort.numel() * env.decimation
        z = env.backend.state().qpos[:, 2]
        rel = (z < m.root_pos[start + t, 2] - args.margin) & (fall_rel == horizon)
        fall_rel[rel] = t - 1
        ab = (z < floor_abs) & (fall_abs == horizon)
        fall_abs[ab] = t - 1
    dt = 1.0 / cfg.control_hz

    def summary(steps: torch.Tensor) -> dict:
        seconds = ((steps + 1).clamp(max=horizon) * dt).tolist()
        return {"mean_s": statistics.fmean(seconds), "median_s": statistics.median(seconds),
                "survived": float((steps == horizon).float().mean()), "per_start_s": seconds}

    return {"randomized": randomize, "colliders": cfg.colliders, "relative": summary(fall_rel),
            "absolute": summary(fall_abs), "dc_envelope_share": at_limit / max(samples, 1)}


# ---------------------------------------------------------------------- (b) self-penetration
def robot_pose_table(robot: RobotModel, clip: LibraryClip, stride: int) -> np.ndarray:
    c = clip.clip
    qpos = np.tile(robot.default_qpos(), (c.num_frames, 1))[::stride]
    qpos[:, :3], qpos[:, 3:7] = c.root_pos[::stride], c.root_quat[::stride]
    qpos[:, robot.qpos_addr] = c.joint_pos[::stride]
    return qpos


def penetration_rate(model: mujoco.MjModel, poses: list[np.ndarray]) -> dict:
    """Share of frames (rows of `poses`, in `model`'s qpos layout) with a robot-robot contact deeper than
    PENETRATION_M, and the deepest such contact."""
    data = mujoco.MjData(model)
    robot_geom = model.geom_bodyid > 0
    hits = total = 0
    deepest = 0.0
    pairs: dict[str, int] = {}
    for table in poses:
        for q in table:
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            total += 1
            if data.ncon == 0:
                continue
            con = data.contact
            g1, g2, dist = con.geom1, con.geom2, con.dist
            self_deep = robot_geom[g1] & robot_geom[g2] & (dist < -PENETRATION_M)
            if self_deep.any():
                hits += 1
                deepest = max(deepest, float(-dist[self_deep].min()))
                k = int(np.argmin(np.where(self_deep, dist, np.inf)))
                b1, b2 = sorted((model.body(model.geom_bodyid[g1[k]]).name, model.body(model.geom_bodyid[g2[k]]).name))
                pairs[f"{b1}|{b2}"] = pairs.get(f"{b1}|{b2}", 0) + 1
    top = dict(sorted(pairs.items(), key=lambda kv: -kv[1])[:6])
    return {"frames": total, "rate": hits / max(total, 1), "deepest_m": deepest, "top_pairs": top}


def reference_model(path: Path) -> mujoco.MjModel:
    """The reference's G1 MJCF with its visual meshes left out (they do not collide), compiled as is."""
    tree = ET.parse(path)
    root = tree.getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "mesh" or (child.tag == "geom" and child.get("mesh")):
                parent.remove(child)
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def reference_poses(model: mujoco.MjModel, robot: RobotModel, library: MotionLibrary, stride: int) -> list[np.ndarray]:
    """The library's frames in the reference model's qpos layout (joints matched by name)."""
    addr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
                     for j in robot.spec.joint_names])
    out = []
    for clip in library.clips:
        c = clip.clip
        q = np.zeros((len(c.root_pos[::stride]), model.nq))
        q[:, :3], q[:, 3:7] = c.root_pos[::stride], c.root_quat[::stride]
        q[:, addr] = c.joint_pos[::stride]
        out.append(q)
    return out


# ---------------------------------------------------------------------- (c) throughput
def cpu_throughput(env: HumanoidEnv, start: torch.Tensor, args: argparse.Namespace) -> dict:
    """Physics steps/s from the clip starts of (a) with their targets (env: a HumanoidEnv over those clips)."""
    sim, m_states = env.sim, env.motions
    model = sim.model
    env.reset_to(torch.arange(START_COUNT), start)
    state = env.backend.state()
    qpos0, qvel0 = state.qpos.double().numpy().copy(), state.qvel.double().numpy().copy()
    targets = [m_states.joint_pos[start + t].double().numpy() for t in range(1, THROUGHPUT_CONTROL_STEPS + 1)]
    substeps = env.decimation

    def single() -> float:
        data = mujoco.MjData(model)
        steps = 0
        t0 = time.perf_counter()
        for w in range(0, START_COUNT, 4):  # 16 starts, 50 control steps each
            data.qpos[:], data.qvel[:] = qpos0[w], qvel0[w]
            data.qacc_warmstart[:] = 0.0
            mujoco.mj_forward(model, data)
            for tgt in targets:
                data.ctrl[:] = tgt[w]
                for _ in range(substeps):
                    mujoco.mj_step(model, data)
                steps += substeps
        return steps / (time.perf_counter() - t0)

    def batched(threads: int) -> float:
        backend = MujocoCpuBackend(sim, START_COUNT, threads=threads)
        ids = torch.arange(START_COUNT)
        backend.set_state(ids, torch.from_numpy(qpos0), torch.from_numpy(qvel0))
        t0 = time.perf_counter()
        for tgt in targets:
            backend.step(torch.from_numpy(tgt), substeps)
            backend.state()
        return START_COUNT * substeps * len(targets) / (time.perf_counter() - t0)

    out = {"single_thread_mj_step": max(single() for _ in range(args.repeats)),
           "batched_1_thread": max(batched(1) for _ in range(args.repeats))}
    if args.threads > 1:
        out[f"batched_{args.threads}_threads"] = max(batched(args.threads) for _ in range(args.repeats))
    return out


# ---------------------------------------------------------------------- model facts
def model_facts(robot: RobotModel, sim: SimModel) -> dict:
    m = sim.model
    feet = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in foot_bodies(robot)}
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0 and (m.geom_contype[g] or m.geom_conaffinity[g])]
    on_feet = [g for g in robot_geoms if m.geom_bodyid[g] in feet]
    floor = next(g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE)
    gain = {int(t) for t in m.actuator_gaintype}
    dc = int(mujoco.mjtGain.mjGAIN_DCMOTOR) in gain
    return {
        "actuator": "dc-motor" if dc else "clamped PD (position actuator, constant forcerange)",
        "foot_geoms": len(on_feet), "foot_priority": sorted({int(m.geom_priority[g]) for g in on_feet}),
        "foot_friction": sorted({round(float(m.geom_friction[g, 0]), 4) for g in on_feet}),
        "robot_priority": sorted({int(m.geom_priority[g]) for g in robot_geoms}),
        "robot_condim": sorted({int(m.geom_condim[g]) for g in robot_geoms}),
        "floor_friction": round(float(m.geom_friction[floor, 0]), 4), "floor_condim": int(m.geom_condim[floor]),
        "excluded_pairs": len(sim.excluded_pairs),
    }


def effective_foot_friction(robot: RobotModel, sim: SimModel) -> float:
    """Tangential friction of a contact between a foot collider and the floor in the nominal model: the
    robot standing in its default pose, 1 mm into the floor."""
    m = sim.model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.default_qpos()
    feet = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in foot_bodies(robot)}
    for _ in range(200):
        mujoco.mj_forward(m, d)
        low = [c for c in d.contact[:d.ncon] if m.geom_bodyid[c.geom1] in feet or m.geom_bodyid[c.geom2] in feet]
        if low:
            return float(low[0].friction[0])
        d.qpos[2] -= 0.002
    return float("nan")


# ---------------------------------------------------------------------- report
def markdown(res: dict) -> str:
    lines = [f"### env_parity — {res['label']} ({res['machine']})", "",
             f"actuator: {res['model']['actuator']}; colliders (training default): {res['survival'][0]['colliders']}; "
             f"foot priority {res['model']['foot_priority']}, foot friction {res['model']['foot_friction']}, "
             f"robot condim {res['model']['robot_condim']}, effective foot–floor friction "
             f"{res['effective_foot_floor_friction']:.3g}", "",
             f"starts: {START_COUNT} over {', '.join(res['clips'])}", "",
             "| measurement | value |", "|---|---|"]
    for s in res["survival"]:
        tag = "training model DR (COM, mass, friction)" if s["randomized"] else "no DR"
        r, a = s["relative"], s["absolute"]
        lines.append(f"| open-loop survival, {tag}: root < clip − {res['args']['margin']} m | mean "
                     f"{r['mean_s']:.2f} s, median {r['median_s']:.2f} s, {100 * r['survived']:.0f} % reach "
                     f"{res['args']['horizon']:g} s; torques beyond the DC envelope: "
                     f"{100 * s['dc_envelope_share']:.2f} % of joint samples |")
        lines.append(f"| open-loop survival, {tag}: root < {res['args']['fall_fraction']} × standing | mean "
                     f"{a['mean_s']:.2f} s, median {a['median_s']:.2f} s, {100 * a['survived']:.0f} % reach "
                     f"{res['args']['horizon']:g} s |")
    if res.get("random_actions"):
        r = res["random_actions"]
        lines.append(f"| random actions ({RANDOM_STEPS} steps × {START_COUNT} worlds): torques beyond the DC envelope"
                     f" | {100 * r['beyond_share']:.2f} % of joint samples; joints above v_max "
                     f"{100 * r['speed_over_limit_share']:.2f} %, p99 |v|/v_max {r['speed_p99']:.2f} |")
    for style, p in res["penetration"].items():
        lines.append(f"| self-penetration > 1 cm, {style} ({p['frames']} frames) | {100 * p['rate']:.1f} % "
                     f"(deepest {100 * p['deepest_m']:.1f} cm) |")
    for k, v in res["throughput"].items():
        lines.append(f"| CPU physics steps/s, {k.replace('_', ' ')} | {v:,.0f} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--label", default="")
    p.add_argument("--lafan", type=Path, default=LAFAN)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=5.0, help="seconds")
    p.add_argument("--margin", type=float, default=0.25, help="fall: root below the clip's root height minus this (m)")
    p.add_argument("--fall-fraction", type=float, default=0.5, help="absolute fall: root below this × standing height")
    p.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--styles", nargs="*", default=list(COLLIDER_STYLES), help="collider styles for (b)")
    p.add_argument("--stride", type=int, default=1, help="every n-th frame for (b)")
    p.add_argument("--reference-mjcf", type=Path, help="the reference's G1 MJCF, for (b)")
    p.add_argument("--colliders", choices=COLLIDER_STYLES, help="collider style of (a) and (c); EnvConfig's default")
    p.add_argument("--actuator", help="build_sim_model's actuator model for (a) and (c), where it has one")
    p.add_argument("--skip", nargs="*", default=[], choices=["survival", "random", "penetration", "throughput"])
    args = p.parse_args()
    torch.set_num_threads(1)

    robot = RobotModel.load(get_registry().robot("g1"))
    library = load_library(robot, args.lafan)
    cfg = env_config(args, randomize=False)
    horizon = round(args.horizon * cfg.control_hz)
    chosen, clip_ids, frames = choose_starts(library.clips, horizon, args.seed)
    sim = build_sim_model(robot, physics_hz=cfg.physics_hz, colliders=cfg.colliders, **build_kwargs(args))
    res: dict = {"label": args.label, "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                 "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                 "simulator": simulator_line(), "model": model_facts(robot, sim),
                 "effective_foot_floor_friction": effective_foot_friction(robot, sim),
                 "clips": [c.clip.name for c in chosen], "start_frames": frames.tolist(),
                 "survival": [], "random_actions": {}, "penetration": {}, "throughput": {}}
    t0 = time.perf_counter()
    if "survival" not in args.skip:
        for randomize in (True, False):
            res["survival"].append(open_loop_survival(robot, library, chosen, clip_ids, frames, args,
                                                      randomize=randomize))
    if "random" not in args.skip:
        env = HumanoidEnv(robot, cfg, library, sim=sim, clips=chosen)
        start = env.motions.flat_index(torch.as_tensor(clip_ids), torch.as_tensor(frames))
        res["random_actions"] = random_action_torques(robot, library, chosen, start, args)
    print(f"survival {time.perf_counter() - t0:.0f} s", flush=True)
    if "penetration" not in args.skip:
        poses = [robot_pose_table(robot, c, args.stride) for c in library.clips]
        for style in args.styles:
            res["penetration"][style] = penetration_rate(build_sim_model(robot, colliders=style).model, poses)
            print(f"penetration {style} {time.perf_counter() - t0:.0f} s", flush=True)
        if args.reference_mjcf:
            ref = reference_model(args.reference_mjcf)
            res["penetration"]["reference MJCF"] = penetration_rate(ref, reference_poses(ref, robot, library,
                                                                                       args.stride))
    if "throughput" not in args.skip:
        env = HumanoidEnv(robot, cfg, library, sim=sim, clips=chosen)
        start = env.motions.flat_index(torch.as_tensor(clip_ids), torch.as_tensor(frames))
        res["throughput"] = cpu_throughput(env, start, args)
    if not res["survival"]:
        res["survival"] = [{"colliders": cfg.colliders}]
    table = markdown(res) if "survival" not in args.skip else json.dumps(res["penetration"], indent=1)
    print(table)
    res["markdown"] = table
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
