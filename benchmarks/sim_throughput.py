"""Benchmark: physics steps/s of the G1 training model (build_sim_model) in MuJoCo-Warp, raw and through
MujocoWarpBackend, next to the CPU backend, plus a CPU↔GPU parity check on 100 states.

  (a) raw MuJoCo-Warp: 4 substeps of mjw.step in one captured CUDA graph, random PD targets around the
      default pose copied into d.ctrl before each launch, nconmax 64 / njmax 300 per world;
  (b) MujocoWarpBackend.step + state() at 1024, 4096 and 8192 worlds;
  (c) MujocoCpuBackend (mujoco.batch) on 2 threads at 64 and 256 worlds;
  (d) parity: the CPU backend and MujocoWarpBackend on the device step the same 100 states (standing,
      pressed into the floor, lying, and mid-motion frames with --clip) with the same PD targets; the
      criteria are those of tests/test_sim_backends.py, which imports them from here.

Every path starts from the same perturbed standing states and gets the same targets, so the robots meet the
floor alike; the first call (warp's compile, graph capture) is timed separately and kept out of the rate.
`--colliders fitted capsules` measures each collider style of the training model (EnvConfig.colliders) in
turn, in the same run, and records the style in every row; the box-box parity states exist only where the
model has boxes ("fitted").
Usage (a GPU machine without network; repo installed with `pip install --no-deps -e . -e plugins/ufo_robots`):
  python benchmarks/sim_throughput.py --out sim.json [--clip ../shared/data/motions/lafan1_g1/walk1_subject1.csv]
  python benchmarks/sim_throughput.py --colliders fitted capsules --out sim.json   # both styles, one run
  python benchmarks/sim_throughput.py --quick --out quick.json     # tiny sizes; also on warp's CPU device
  python benchmarks/sim_throughput.py --colliders capsules --raw-variants no-sensors condim1-off-feet --parity-states 0
  python benchmarks/sim_throughput.py --worlds --parity-states 0 --cpu-worlds 64 256   # CPU backend only
Without the Menagerie package, point UFO_G1_MJCF at the stripped model that `ufo robot simplify g1` writes
(it compiles to the same training model). Pointed at another G1 MJCF with the same joint and body names (the
reference's capsule G1 with its mesh geoms deleted, for one), it times that model with our actuators, options
and sensors: `UFO_G1_MJCF=ref_g1.xml python benchmarks/sim_throughput.py --colliders fitted ...`.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from ufo_robots.g1 import g1_spec

from ufo_core.robot.model import RobotModel
from ufo_core.robot.simplify import geom_type_counts
from ufo_core.sim.backend import SimBackend
from ufo_core.sim.cpu import MujocoCpuBackend
from ufo_core.sim.model_builder import SimModel, build_sim_model, foot_bodies
from ufo_core.sim.warp import MujocoWarpBackend, cuda_available
from ufo_core.versions import simulator_line

SUBSTEPS = 4  # physics steps per control step (200 Hz physics, 50 Hz control)
NCONMAX, NJMAX = 64, 300
#: Parity criteria. After one control step from the same state with the same PD targets, every joint
#: position and the root position agree within these (rad, m); mjwarp is float32, MuJoCo float64.
STEP_JOINT_TOL, STEP_ROOT_TOL = 1e-3, 1e-3
#: Over a standing rollout of ROLLOUT_STEPS control steps with the same targets: joint MAE (rad) and the
#: largest root-height difference (m). Zero-action standing on this G1 tips forward after about 1 s (the
#: ankle PD is far below m·g·h), so this compares trajectories; it does not ask the robot to stand.
ROLLOUT_STEPS, ROLLOUT_JOINT_MAE, ROLLOUT_HEIGHT_TOL = 50, 0.02, 0.02
#: Frame rate of the LAFAN1 G1 CSVs (root xyz, quaternion xyzw, 29 joints per row).
CLIP_FPS = 30.0


# ---------------------------------------------------------------------- states
def load_g1(colliders: str = "fitted") -> tuple[RobotModel, SimModel]:
    """The G1 and its training model with the given collider style. Taken from the plugin module rather than
    the registry, so that only ufo_core and ufo_robots need to be importable."""
    robot = RobotModel.load(g1_spec())
    return robot, build_sim_model(robot, colliders=colliders)


def has_boxes(model: mujoco.MjModel) -> bool:
    return bool(np.any(model.geom_type == mujoco.mjtGeom.mjGEOM_BOX))


def rest_on_floor(model: mujoco.MjModel, qpos: np.ndarray, depth: float) -> np.ndarray:
    """`qpos` with the root moved vertically so that the lowest colliding geom is `depth` m into the floor."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    floor = next(g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE)
    colliding = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0
                 and (model.geom_contype[g] & model.geom_conaffinity[floor]
                      or model.geom_conaffinity[g] & model.geom_contype[floor])]
    gap = min(mujoco.mj_geomDistance(model, data, floor, g, 10.0, None) for g in colliding)
    out = qpos.copy()
    out[2] -= gap + depth
    return out


def has_box_box_contact(model: mujoco.MjModel, qpos: np.ndarray) -> bool:
    """Whether C MuJoCo finds a contact between two boxes at `qpos`. mjwarp 4.0 collides box pairs with its
    convex (CCD) path unless mjDSBL_NATIVECCD is set, and that yields fewer contacts than C's box-box
    collider (1 against 3 in a deep hip-wrist overlap), so such states are not expected to match."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    box = mujoco.mjtGeom.mjGEOM_BOX
    return any(model.geom_type[g1] == box and model.geom_type[g2] == box
               for g1, g2 in zip(data.contact.geom1, data.contact.geom2, strict=True))


def clip_states(robot: RobotModel, model: mujoco.MjModel, path: Path, count: int, rng: np.random.Generator,
                *, box_box: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """`count` random frames of a LAFAN1 G1 CSV as (qpos, qvel), qvel by finite difference to the next frame:
    frames with a box-box contact if `box_box`, else frames without one."""
    table = np.loadtxt(path, delimiter=",", ndmin=2)
    qpos = np.tile(robot.default_qpos(), (len(table), 1))
    qpos[:, :3] = table[:, :3]
    quat = table[:, [6, 3, 4, 5]]  # xyzw -> wxyz
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, robot.qpos_addr] = table[:, 7:7 + len(robot.qpos_addr)]
    candidates = (f for f in rng.permutation(len(table) - 1) if has_box_box_contact(model, qpos[f]) == box_box)
    frames = [f for f, _ in zip(candidates, range(count), strict=False)]
    if len(frames) < count:
        raise ValueError(f"{path} has only {len(frames)} frames {'with' if box_box else 'without'} box-box contacts")
    qvel = np.zeros((count, model.nv))
    for i, f in enumerate(frames):
        mujoco.mj_differentiatePos(model, qvel[i], 1.0 / CLIP_FPS, qpos[f], qpos[f + 1])
    return qpos[frames], qvel


def make_state(kind: str, robot: RobotModel, model: mujoco.MjModel,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One (qpos, qvel) of a kind: standing (default pose at standing height, small joint noise, at rest),
    contact (larger noise and velocities, pressed 5 mm into the floor) or lying (root turned 90° about x,
    on the floor, moving)."""
    qpos, qvel, nj = robot.default_qpos(), np.zeros(model.nv), len(robot.qpos_addr)
    if kind == "standing":
        qpos[robot.qpos_addr] += rng.normal(0.0, 0.02, nj)
        return qpos, qvel
    qpos[robot.qpos_addr] += rng.normal(0.0, 0.1, nj)
    if kind == "contact":
        return rest_on_floor(model, qpos, 0.005), rng.normal(0.0, 0.5, model.nv)
    qpos[3:7] = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
    return rest_on_floor(model, qpos, 0.002), rng.normal(0.0, 0.2, model.nv)


def states(kind: str, robot: RobotModel, sim: SimModel, count: int, *, clip: Path | None = None,
           seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """`count` (qpos, qvel) of one kind: those of `make_state`, or frames of `clip`: motion (without
    box-box contacts) or motion_box_box (with them)."""
    rng = np.random.default_rng(seed)
    if kind.startswith("motion"):
        if clip is None:
            raise ValueError("motion states need a clip")
        qpos, qvel = clip_states(robot, sim.model, clip, count, rng, box_box=kind == "motion_box_box")
    else:
        qpos, qvel = (np.array(x) for x in zip(*(make_state(kind, robot, sim.model, rng) for _ in range(count)),
                                               strict=True))
    return torch.tensor(qpos, dtype=torch.float32), torch.tensor(qvel, dtype=torch.float32)


def parity_states(robot: RobotModel, sim: SimModel, count: int, *, clip: Path | None = None,
                  seed: int = 0) -> tuple[list[str], torch.Tensor, torch.Tensor]:
    """`count` labelled states cycling through standing, contact, lying and, with a clip, both motion kinds
    (motion_box_box only where the model has boxes)."""
    kinds = ["standing", "contact", "lying"]
    if clip:
        kinds += ["motion", "motion_box_box"] if has_boxes(sim.model) else ["motion"]
    labels = [kinds[i % len(kinds)] for i in range(count)]
    qpos, qvel = torch.zeros(count, sim.model.nq), torch.zeros(count, sim.model.nv)
    for kind in kinds:
        rows = [i for i, k in enumerate(labels) if k == kind]
        if rows:
            qpos[rows], qvel[rows] = states(kind, robot, sim, len(rows), clip=clip, seed=seed)
    return labels, qpos, qvel


def pd_targets(robot: RobotModel, count: int, worlds: int, scale: float, seed: int = 0) -> list[torch.Tensor]:
    """`count` (worlds, nu) PD target sets: the default pose plus Gaussian noise of `scale` rad."""
    gen = torch.Generator().manual_seed(seed)
    default = torch.tensor(robot.spec.default_pos, dtype=torch.float32)
    return [default + scale * torch.randn(worlds, len(default), generator=gen) for _ in range(count)]


# ---------------------------------------------------------------------- parity
def _start(backends: tuple[SimBackend, ...], qpos: torch.Tensor, qvel: torch.Tensor) -> None:
    for b in backends:
        b.set_state(torch.arange(len(qpos), device=b.device), qpos.to(b.device), qvel.to(b.device))


def step_errors(cpu: SimBackend, gpu: SimBackend, robot: RobotModel, qpos: torch.Tensor, qvel: torch.Tensor,
                target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per world, after one control step: the largest joint-position difference (rad) and the distance
    between the root positions (m)."""
    _start((cpu, gpu), qpos, qvel)
    for b in (cpu, gpu):
        b.step(target.to(b.device), SUBSTEPS)
    a, g = cpu.state().qpos.cpu(), gpu.state().qpos.cpu()
    joints = torch.as_tensor(robot.qpos_addr)
    return (a[:, joints] - g[:, joints]).abs().amax(1), (a[:, :3] - g[:, :3]).norm(dim=1)


def rollout_errors(cpu: SimBackend, gpu: SimBackend, robot: RobotModel, qpos: torch.Tensor, qvel: torch.Tensor,
                   targets: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per world, over a rollout with one target set per control step: the joint-position MAE (rad) and the
    largest root-height difference (m)."""
    _start((cpu, gpu), qpos, qvel)
    joints = torch.as_tensor(robot.qpos_addr)
    mae, height = torch.zeros(len(qpos)), torch.zeros(len(qpos))
    for target in targets:
        for b in (cpu, gpu):
            b.step(target.to(b.device), SUBSTEPS)
        a, g = cpu.state().qpos.cpu(), gpu.state().qpos.cpu()
        mae += (a[:, joints] - g[:, joints]).abs().mean(1) / len(targets)
        height = torch.maximum(height, (a[:, 2] - g[:, 2]).abs())
    return mae, height


def parity(robot: RobotModel, sim: SimModel, count: int, device: str, clip: Path | None,
           rollout_steps: int = ROLLOUT_STEPS) -> dict:
    """(d): one control step from `count` states, then a rollout from them. The one-step criteria apply to
    every kind but motion_box_box, the rollout criteria to the standing states; the rest is reported (lying
    and pressed robots are chaotic over a rollout; box-box contacts differ by design, see has_box_box_contact)."""
    labels, qpos, qvel = parity_states(robot, sim, count, clip=clip)
    cpu = MujocoCpuBackend(sim, count, threads=2)
    gpu = MujocoWarpBackend(sim, count, device=device, nconmax=NCONMAX, njmax=NJMAX)
    joint, root = step_errors(cpu, gpu, robot, qpos, qvel, pd_targets(robot, 1, count, 0.1)[0])
    mae, height = rollout_errors(cpu, gpu, robot, qpos, qvel, pd_targets(robot, rollout_steps, count, 0.05, seed=1))
    gpu.check()
    by_kind = {}
    for kind in dict.fromkeys(labels):
        mask = torch.tensor([k == kind for k in labels])
        by_kind[kind] = {"worlds": int(mask.sum()), "step_joint_max": float(joint[mask].max()),
                         "step_root_max": float(root[mask].max()), "rollout_joint_mae_max": float(mae[mask].max()),
                         "rollout_height_max": float(height[mask].max())}
    checked = torch.tensor([k != "motion_box_box" for k in labels])
    standing = by_kind["standing"]
    passed = (joint[checked].max() <= STEP_JOINT_TOL and root[checked].max() <= STEP_ROOT_TOL
              and standing["rollout_joint_mae_max"] <= ROLLOUT_JOINT_MAE
              and standing["rollout_height_max"] <= ROLLOUT_HEIGHT_TOL)
    return {"states": count, "rollout_steps": rollout_steps, "by_kind": by_kind, "passed": bool(passed)}


# ---------------------------------------------------------------------- throughput
def _sync(device: str) -> None:
    if device.startswith("cuda"):
        wp.synchronize_device(device)


def _rate(name: str, worlds: int, steps: int, first_s: float, seconds: float) -> dict:
    return {"path": name, "worlds": worlds, "control_steps": steps, "first_call_s": first_s,
            "physics_steps_per_s": worlds * steps * SUBSTEPS / seconds}


def _no_sensors(robot: RobotModel, mjm: mujoco.MjModel) -> None:
    mjm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR


def _condim1_off_feet(robot: RobotModel, mjm: mujoco.MjModel) -> None:
    """The reference G1's contact dimensions: frictionless (condim 1) everywhere but on the feet."""
    feet = {mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, name) for name in foot_bodies(robot)}
    robot_geoms = mjm.geom_bodyid > 0
    mjm.geom_condim[robot_geoms & ~np.isin(mjm.geom_bodyid, list(feet))] = 1


def _solver_10_20(robot: RobotModel, mjm: mujoco.MjModel) -> None:
    """The solver caps of MuJoCo-Warp's own G1 benchmark and mjlab's velocity task (the reference's: 100 / 50)."""
    mjm.opt.iterations, mjm.opt.ls_iterations = 10, 20


def _sparse_jacobian(robot: RobotModel, mjm: mujoco.MjModel) -> None:
    """Sparse constraint Jacobian, as MuJoCo-Warp's own G1 benchmark uses (auto picks dense below nv 60)."""
    mjm.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE


#: Edits of the training model for the raw path only (`--raw-variants`), to locate what the raw rate costs:
#: the contact sensors (which `MujocoWarpBackend` evaluates in the last substep only) and the contact
#: dimension of non-foot contacts, the solver caps, the Jacobian format. They change what is simulated (or how),
#: so they are diagnostics, not settings. `a+b` on the command line applies several in turn.
RAW_VARIANTS: dict[str, Callable[[RobotModel, mujoco.MjModel], None]] = {
    "no-sensors": _no_sensors, "condim1-off-feet": _condim1_off_feet, "solver-10-20": _solver_10_20,
    "sparse-jacobian": _sparse_jacobian}


def raw_variant(text: str) -> str:
    """argparse type of --raw-variants: one RAW_VARIANTS name or several joined by '+'."""
    unknown = [name for name in text.split("+") if name not in RAW_VARIANTS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown raw variant {', '.join(unknown)}; choose from "
                                         f"{', '.join(sorted(RAW_VARIANTS))}, joined by '+' to combine")
    return text


def raw_warp(robot: RobotModel, sim: SimModel, worlds: int, steps: int, device: str,
             variant: str | None = None, profile: Path | None = None) -> dict:
    """(a): mjw.step ×4 in one CUDA graph (direct calls on warp's CPU device, which has no graphs), on the
    training model or on RAW_VARIANTS edits of it; with `profile`, also a kernel profile (profile_kernels)."""
    mjm = sim.model
    if variant is not None:
        mjm = copy.deepcopy(mjm)
        for name in variant.split("+"):
            RAW_VARIANTS[name](robot, mjm)
    t0 = time.perf_counter()
    with wp.ScopedDevice(device):
        m = mjw.put_model(mjm)
        d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=worlds, nconmax=NCONMAX, njmax=NJMAX)
        m.opt.warn_overflow = 0
        qpos, qvel = states("standing", robot, sim, worlds, seed=2)
        wp.to_torch(d.qpos).copy_(qpos)
        wp.to_torch(d.qvel).copy_(qvel)
        targets = [wp.from_torch(t.to(wp.device_to_torch(device))) for t in pd_targets(robot, 8, worlds, 0.1)]

        def control_step() -> None:
            for _ in range(SUBSTEPS):
                mjw.step(m, d)

        control_step()  # compiles and loads the kernels
        run = control_step
        if wp.get_device(device).is_cuda:
            with wp.ScopedCapture(force_module_load=False) as capture:
                control_step()
            run = functools.partial(wp.capture_launch, capture.graph)
        _sync(device)
        first = time.perf_counter() - t0
        for i in range(10):
            wp.copy(d.ctrl, targets[i % 8])
            run()
        _sync(device)
        t0 = time.perf_counter()
        for i in range(steps):
            wp.copy(d.ctrl, targets[i % 8])
            run()
        _sync(device)
        seconds = time.perf_counter() - t0
        niter = d.solver_niter.numpy()  # Newton iterations of each world's last substep
        if profile is not None:
            profile_kernels(control_step, profile, f"raw mjwarp, {variant or 'training model'}, {worlds} worlds")
    name = "raw mjwarp (CUDA graph)" if wp.get_device(device).is_cuda else "raw mjwarp (no graph on CPU)"
    return {**_rate(f"{name}, {variant}" if variant else name, worlds, steps, first, seconds),
            "solver_niter_mean": float(niter.mean()), "solver_niter_max": int(niter.max())}


def profile_kernels(control_step: Callable[[], None], path: Path, title: str, steps: int = 20) -> None:
    """Appends the GPU kernels of `steps` eager control steps, by total device time, to `path`: where a raw
    step's time goes (collision, solver iterations, sensors). Eager launches, so the profiler sees each kernel."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for _ in range(steps):
            control_step()
        wp.synchronize()
    table = prof.key_averages().table(sort_by="cuda_time_total", row_limit=40, max_name_column_width=70)
    with path.open("a") as f:
        f.write(f"## {title}: {steps} control steps\n{table}\n")


def through_backend(name: str, make: Callable[[], SimBackend], robot: RobotModel, sim: SimModel, worlds: int,
                    steps: int, device: str) -> dict:
    """(b), (c): backend.step + backend.state() per control step."""
    t0 = time.perf_counter()
    backend = make()
    qpos, qvel = states("standing", robot, sim, worlds, seed=2)
    _start((backend,), qpos, qvel)
    targets = [t.to(backend.device) for t in pd_targets(robot, 8, worlds, 0.1)]
    backend.step(targets[0], SUBSTEPS)
    backend.state()
    _sync(device)
    first = time.perf_counter() - t0
    for i in range(10):
        backend.step(targets[i % 8], SUBSTEPS)
        backend.state()
    _sync(device)
    t0 = time.perf_counter()
    for i in range(steps):
        backend.step(targets[i % 8], SUBSTEPS)
        backend.state()
    _sync(device)
    seconds = time.perf_counter() - t0
    result = _rate(name, worlds, steps, first, seconds)
    if isinstance(backend, MujocoWarpBackend):
        result["overflowed"] = backend.overflowed()
    return result


# ---------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    parser.add_argument("--clip", type=Path, default=None, help="a LAFAN1 G1 CSV for mid-motion parity states")
    parser.add_argument("--device", default=None, help="warp device (default: cuda:0 if available, else cpu)")
    parser.add_argument("--worlds", type=int, nargs="*", default=[1024, 4096, 8192],
                        help="MuJoCo-Warp sizes (none: skip MuJoCo-Warp)")
    parser.add_argument("--cpu-worlds", type=int, nargs="*", default=[64, 256])
    parser.add_argument("--colliders", nargs="+", choices=["fitted", "capsules"], default=["fitted"],
                        help="collider styles of the training model, each measured in turn (EnvConfig.colliders)")
    parser.add_argument("--raw-variants", nargs="*", type=raw_variant, default=[],
                        help=f"also time the raw path on these edits of the model (diagnostics: "
                             f"{', '.join(sorted(RAW_VARIANTS))}; 'a+b' combines)")
    parser.add_argument("--profile-kernels", type=Path, default=None,
                        help="append a GPU kernel profile of each raw path at the largest size to this text file")
    parser.add_argument("--cpu-threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=200, help="timed control steps per GPU measurement")
    parser.add_argument("--cpu-steps", type=int, default=50, help="timed control steps per CPU measurement")
    parser.add_argument("--parity-states", type=int, default=100, help="0: no parity check")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, to check that the script runs")
    args = parser.parse_args()
    rollout = ROLLOUT_STEPS
    if args.quick:
        args.worlds, args.cpu_worlds, args.steps, args.cpu_steps, args.parity_states = [4], [4], 3, 3, 6
        rollout = 5
    device = args.device or ("cuda:0" if cuda_available() else "cpu")
    card = torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu (warp CPU device)"

    rows, checks, models = [], {}, {}
    for style in args.colliders:
        robot, sim = load_g1(style)
        models[style] = geom_type_counts(sim.model)
        largest = max(args.worlds, default=None)
        runs = [functools.partial(raw_warp, robot, sim, w, args.steps, device, v,
                                  args.profile_kernels if w == largest and device.startswith("cuda") else None)
                for v in (None, *args.raw_variants) for w in args.worlds]
        runs += [functools.partial(through_backend, "MujocoWarpBackend",
                                   lambda w=w, s=sim: MujocoWarpBackend(s, w, device=device), robot, sim, w, args.steps,
                                   device) for w in args.worlds]
        runs += [functools.partial(through_backend, f"MujocoCpuBackend ({args.cpu_threads} threads)",
                                   lambda w=w, s=sim: MujocoCpuBackend(s, w, threads=args.cpu_threads),
                                   robot, sim, w, args.cpu_steps, "cpu") for w in args.cpu_worlds]
        style_rows = []
        for run in runs:  # each row printed as it lands, so a run cut short by a time limit still reports
            style_rows.append(run())
            print(f"{style}: {style_rows[-1]}", flush=True)
        rows += [{"colliders": style, **r} for r in style_rows]
        if args.parity_states:
            checks[style] = parity(robot, sim, args.parity_states, device, args.clip, rollout)

    print(f"device: {card}; {simulator_line()}; {SUBSTEPS} substeps, nconmax {NCONMAX}, njmax {NJMAX}")
    for style, counts in models.items():
        print(f"colliders {style}: geoms {', '.join(f'{n} {c}' for n, c in counts.items())}")
    print("\n| colliders | path | worlds | physics steps/s | first call s (compile, capture) "
          "| solver iterations, mean / max |")
    print("|---|---|---:|---:|---:|---:|")
    for r in rows:
        niter = f"{r['solver_niter_mean']:.1f} / {r['solver_niter_max']}" if "solver_niter_mean" in r else "–"
        print(f"| {r['colliders']} | {r['path']} | {r['worlds']} | {r['physics_steps_per_s']:,.0f} "
              f"| {r['first_call_s']:.1f} | {niter} |")
    for style, check in checks.items():
        verdict = "PASS" if check["passed"] else "FAIL"
        print(f"\nparity ({style}) on {check['states']} states: {verdict} (one step, all but motion_box_box: "
              f"joints ≤ {STEP_JOINT_TOL} rad, root ≤ {STEP_ROOT_TOL} m; {check['rollout_steps']}-step rollout "
              f"of the standing states: joint MAE ≤ {ROLLOUT_JOINT_MAE} rad, root height ≤ {ROLLOUT_HEIGHT_TOL} m)")
        print("| states | worlds | step: joint max, rad | step: root max, m | rollout: joint MAE max, rad "
              "| rollout: height max, m |")
        print("|---|---:|---:|---:|---:|---:|")
        for kind, e in check["by_kind"].items():
            print(f"| {kind} | {e['worlds']} | {e['step_joint_max']:.1e} | {e['step_root_max']:.1e} "
                  f"| {e['rollout_joint_mae_max']:.1e} | {e['rollout_height_max']:.1e} |")
    if args.out:
        args.out.write_text(json.dumps({"device": card, "warp_device": device, "simulator": simulator_line(),
                                        "substeps": SUBSTEPS, "nconmax": NCONMAX, "njmax": NJMAX,
                                        "colliders": args.colliders, "geoms": models, "throughput": rows,
                                        "parity": checks}, indent=2))


if __name__ == "__main__":
    main()
