"""MujocoWarpBackend against MujocoCpuBackend, its reference, on warp's CPU device, plus the rest of the
backend contract: state layout, per-world model fields, overflow and divergence reporting.

The states, PD targets and tolerances come from benchmarks/sim_throughput.py, which runs the same parity
check on 100 states on a GPU. Warp compiles the G1 kernels on first use (about a minute on one core) and
caches them in $WARP_CACHE_PATH, by default ~/.cache/ufo/warp here, so later runs take seconds.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp")
import warp as wp

from ufo_core.sim.backend import SimulationFailed
from ufo_core.sim.cpu import MujocoCpuBackend
from ufo_core.sim.warp import MujocoWarpBackend, cuda_available

# Warp reads this when it initialises, which happens lazily, on the first backend.
os.environ.setdefault("WARP_CACHE_PATH", str(Path.home() / ".cache" / "ufo" / "warp"))
# LLVM's default inlining instead of warp's aggressive CPU defaults: on a 2-core machine the cold compile of
# the G1 kernels takes about 50 s instead of 65-80 s, and the kernels even run a little faster.
wp.config.cpu_compiler_flags = "-march=native"

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT.parent / "shared" / "data" / "motions" / "lafan1_g1" / "walk1_subject1.csv"
WORLDS = 6


def _load_benchmark():
    spec = importlib.util.spec_from_file_location("sim_throughput", ROOT / "benchmarks" / "sim_throughput.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench = _load_benchmark()


@pytest.fixture(scope="module")
def g1():
    return bench.load_g1()


@pytest.fixture(scope="module")
def pair(g1):
    """A CPU and a warp backend of WORLDS worlds; tests set every world's state before using them."""
    _, sim = g1
    return MujocoCpuBackend(sim, WORLDS, threads=2), MujocoWarpBackend(sim, WORLDS, device="cpu")


@pytest.mark.parametrize("kind", ["standing", "contact", "lying", "motion"])
def test_one_control_step_matches_cpu(g1, pair, kind):
    if kind == "motion" and not CLIP.exists():
        pytest.skip(f"no LAFAN1 G1 clip at {CLIP}")
    robot, sim = g1
    qpos, qvel = bench.states(kind, robot, sim, WORLDS, clip=CLIP)
    target = bench.pd_targets(robot, 1, WORLDS, 0.1)[0]
    joint, root = bench.step_errors(*pair, robot, qpos, qvel, target)
    assert joint.max() <= bench.STEP_JOINT_TOL, f"{kind}: joint errors {joint.tolist()} rad"
    assert root.max() <= bench.STEP_ROOT_TOL, f"{kind}: root errors {root.tolist()} m"
    pair[1].check()


@pytest.mark.parametrize("kind", ["standing", "contact"])
def test_contact_forces_after_one_control_step_match_cpu(g1, pair, kind):
    # The warp backend evaluates the contact sensors in the last substep only (the CPU backend in every one):
    # both must report the forces of that last substep. Measured: within 4e-3 N of each other, feet ~200 N.
    robot, sim = g1
    qpos, qvel = bench.states(kind, robot, sim, WORLDS)
    target = bench.pd_targets(robot, 1, WORLDS, 0.1)[0]
    for backend in pair:
        backend.set_state(torch.arange(WORLDS), qpos, qvel)
        backend.step(target, bench.SUBSTEPS)
    cpu, gpu = (b.state().contact_force for b in pair)
    feet = [sim.sensor_bodies.index(f"{side}_ankle_roll_link") for side in ("left", "right")]
    assert (cpu[:, feet, 2].sum(1) > 50.0).sum() >= WORLDS // 2  # feet on the floor: forces worth comparing
    torch.testing.assert_close(gpu, cpu, atol=0.05, rtol=1e-3)


def test_standing_rollout_matches_cpu(g1, pair):
    robot, sim = g1
    qpos, qvel = bench.states("standing", robot, sim, WORLDS)
    targets = bench.pd_targets(robot, bench.ROLLOUT_STEPS, WORLDS, 0.05, seed=1)
    mae, height = bench.rollout_errors(*pair, robot, qpos, qvel, targets)
    assert mae.max() <= bench.ROLLOUT_JOINT_MAE, f"joint MAE {mae.tolist()} rad"
    assert height.max() <= bench.ROLLOUT_HEIGHT_TOL, f"root height errors {height.tolist()} m"
    pair[1].check()


def test_state_layout_and_root_velocity(g1, pair):
    robot, sim = g1
    m = sim.model
    qpos, qvel = bench.states("contact", robot, sim, WORLDS)
    for backend in pair:
        backend.set_state(torch.arange(WORLDS), qpos, qvel)
        backend.step(bench.pd_targets(robot, 1, WORLDS, 0.1)[0], bench.SUBSTEPS)
        s = backend.state()
        shapes = {"qpos": (m.nq,), "qvel": (m.nv,), "body_pos": (m.nbody - 1, 3), "body_quat": (m.nbody - 1, 4),
                  "body_lin_vel": (m.nbody - 1, 3), "body_ang_vel": (m.nbody - 1, 3),
                  "contact_force": (len(sim.sensor_bodies), 3), "actuator_force": (m.nu,)}
        for name, shape in shapes.items():
            value = getattr(s, name)
            assert value.shape == (WORLDS, *shape), name
            assert value.dtype == torch.float32 and value.device == backend.device, name
        torch.testing.assert_close(s.body_lin_vel[:, 0], s.qvel[:, :3], atol=1e-5, rtol=0)
        # The free joint's angular velocity is in the root frame; SimState's is in the world frame.
        ang = np.array([_rotate(q, w) for q, w in zip(s.body_quat[:, 0].double().numpy(),
                                                      s.qvel[:, 3:6].double().numpy(), strict=True)])
        np.testing.assert_allclose(s.body_ang_vel[:, 0].numpy(), ang, atol=1e-5)


def test_model_fields_round_trip_and_a_heavier_torso_changes_the_dynamics(g1):
    robot, sim = g1
    worlds, nbody = 4, sim.model.nbody
    torso = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, robot.spec.key_bodies.torso)
    qpos, qvel = bench.states("standing", robot, sim, 1)
    qpos, qvel = qpos.expand(worlds, -1), qvel.expand(worlds, -1)
    targets = bench.pd_targets(robot, 10, 1, 0.05)
    finals = []
    for backend in (MujocoCpuBackend(sim, worlds, threads=2), MujocoWarpBackend(sim, worlds, device="cpu")):
        mass = backend.model_field("body_mass")
        assert mass.shape == (worlds, nbody)
        mass[1::2, torso] *= 3.0
        backend.set_model_field("body_mass", mass)
        torch.testing.assert_close(backend.model_field("body_mass"), mass)
        friction = backend.model_field("geom_friction")
        assert friction.shape == (worlds, sim.model.ngeom, 3)
        backend.set_model_field("geom_friction", friction * 0.9)
        torch.testing.assert_close(backend.model_field("geom_friction"), friction * 0.9)
        ipos = backend.model_field("body_ipos")
        assert ipos.shape == (worlds, nbody, 3)
        backend.set_model_field("body_ipos", ipos)
        with pytest.raises(ValueError, match="not randomisable"):
            backend.model_field("geom_size")
        backend.set_state(torch.arange(worlds), qpos, qvel)
        for target in targets:
            backend.step(target.expand(worlds, -1), bench.SUBSTEPS)
        finals.append(backend.state().qpos.clone())
    cpu, gpu = finals
    heavy, light = cpu[1::2, :3], cpu[0::2, :3]
    assert (heavy - light).norm(dim=1).min() > 1e-3, "tripling the torso mass did not change the root motion"
    torch.testing.assert_close(gpu[:, :3], cpu[:, :3], atol=2e-3, rtol=0)  # per-world masses reach the warp kernels


@pytest.mark.parametrize(("limits", "flag"), [({"nconmax": 1}, "BROADPHASE"), ({"njmax": 8}, "NEFC")])
def test_overflow_is_reported(g1, limits, flag):
    robot, sim = g1
    backend = MujocoWarpBackend(sim, 2, device="cpu", **limits)
    qpos, qvel = bench.states("standing", robot, sim, 2)
    backend.set_state(torch.arange(2), qpos, qvel)
    assert not backend.overflowed()
    backend.step(qpos[:, robot.qpos_addr], bench.SUBSTEPS)
    assert backend.overflowed()
    with pytest.raises(SimulationFailed, match=flag):
        backend.check()


def test_divergence_is_reported(g1):
    robot, sim = g1
    backend = MujocoWarpBackend(sim, 2, device="cpu")
    qpos, qvel = bench.states("standing", robot, sim, 2)
    qvel[1, 0] = float("nan")
    backend.set_state(torch.arange(2), qpos, qvel)
    backend.step(qpos[:, robot.qpos_addr], bench.SUBSTEPS)
    with pytest.raises(SimulationFailed, match=r"non-finite state\) in 1 worlds \(first: \[1\]\)"):
        backend.check()


def test_cuda_available_is_a_bool():
    assert isinstance(cuda_available(), bool)


def _rotate(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, vec, quat)
    return out


def test_raw_variants_change_their_own_setting_on_a_copy(g1):
    """The benchmark's diagnostic edits (RAW_VARIANTS) each change the one thing they are named for, on a copy:
    the training model the backends step stays as built."""
    import copy

    robot, sim = g1
    settings = {"solver caps": lambda m: (m.opt.iterations, m.opt.ls_iterations),
                "jacobian": lambda m: m.opt.jacobian, "flags": lambda m: m.opt.disableflags,
                "condim": lambda m: m.geom_condim.tobytes()}
    expected = {"no-sensors": {"flags"}, "solver-10-20": {"solver caps"}, "sparse-jacobian": {"jacobian"},
                "condim1-off-feet": {"condim"}}
    assert set(expected) == set(bench.RAW_VARIANTS)
    before = copy.deepcopy(sim.model)
    edited = {}
    for name, edit in bench.RAW_VARIANTS.items():
        edited[name] = copy.deepcopy(sim.model)
        edit(robot, edited[name])
        changed = {key for key, get in settings.items() if get(edited[name]) != get(before)}
        assert changed == expected[name], name
        assert all(get(sim.model) == get(before) for get in settings.values()), f"{name} edited the original"
    assert edited["no-sensors"].opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    assert settings["solver caps"](edited["solver-10-20"]) == (10, 20)
    assert edited["sparse-jacobian"].opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    condim = edited["condim1-off-feet"].geom_condim
    feet = [mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bench.foot_bodies(robot)]
    on_feet = np.isin(sim.model.geom_bodyid, feet)
    robot_geoms = sim.model.geom_bodyid > 0
    assert on_feet.any() and (condim[on_feet] == 3).all() and (condim[~robot_geoms] == 3).all()
    assert (condim[robot_geoms & ~on_feet] == 1).all()


def test_raw_variant_names_combine_with_plus_and_unknown_ones_are_refused():
    import argparse

    assert bench.raw_variant("no-sensors+solver-10-20") == "no-sensors+solver-10-20"
    with pytest.raises(argparse.ArgumentTypeError, match=r"unknown raw variant no-such.*no-sensors"):
        bench.raw_variant("no-sensors+no-such")
