"""The G1 training simulation against the reference's (issue 21): DC-motor torque limits, robot-floor friction
and its randomisation, contact dimensions, and the default collider style.

Truth: the torque-speed envelope of mjlab's DC-motor actuator (the reference's), written out here from its
formula — the PD torque clamped to [max(−τ_lim, τ_sat(−1 − v_c/v_max)), min(τ_lim, τ_sat(1 − v_c/v_max))]
with v_c the velocity clipped to ±v_max(1 + τ_lim/τ_sat) — and the PD law; MuJoCo's own contact friction
(`mjContact.friction`) in compiled models; MuJoCo's MJCF default condim (3), which the reference's G1 MJCF
and its mjlab entity (no collision overrides) keep; LAFAN1 G1 frames posed in the training models.
"""

from __future__ import annotations

import copy
import importlib.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.sim.cpu import MujocoCpuBackend
from ufo_core.sim.model_builder import build_sim_model, foot_bodies

ROOT = Path(__file__).resolve().parents[1]
LAFAN = ROOT.parent / "shared" / "data" / "motions" / "lafan1_g1"
#: (joint, effort limit N·m, velocity limit rad/s) of three G1 motor types (the spec's "mode 15" table)
MOTORS = [("left_hip_pitch_joint", 139.0, 20.0), ("right_hip_yaw_joint", 88.0, 32.0),
          ("left_wrist_pitch_joint", 13.4, 27.0)]
VELOCITIES = [-45.0, -25.0, -10.0, -5.0, 0.0, 5.0, 10.0, 19.0, 25.0, 45.0]
TARGET_OFFSETS = [10.0, -10.0, 0.01]  # rad from the current position: saturating both ways, and not at all


def dc_motor_torque(pd: np.ndarray, v: np.ndarray, effort: float, vmax: float) -> np.ndarray:
    """mjlab's DC-motor clip with saturation effort = effort limit (the reference's configuration)."""
    sat = lim = effort
    vc = np.clip(v, -vmax * (1 + lim / sat), vmax * (1 + lim / sat))
    top = np.minimum(sat * (1.0 - vc / vmax), lim)
    bottom = np.maximum(sat * (-1.0 - vc / vmax), -lim)
    return np.minimum(np.maximum(pd, bottom), top)  # torch.clamp(x, min, max): max wins where min > max


def config(n: int, **dr) -> EnvConfig:
    return EnvConfig(num_envs=n, backend="mujoco", threads=2, noise=ObservationNoise(enabled=False),
                     domain_rand=DomainRandomization.off().model_copy(update=dr))


def driven_states(robot, model, joint: str):
    """Worlds in the air, one per (velocity, target offset), with `joint` turning at that velocity; the
    velocities include ± half and 2.5 × the joint's velocity limit."""
    k = robot.spec.joint_names.index(joint)
    dof, qadr, vmax = robot.dof_addr[k], robot.qpos_addr[k], robot.spec.velocity_limit[k]
    cases = [(v, off) for v in [*VELOCITIES, vmax / 2, -vmax / 2, 2.5 * vmax] for off in TARGET_OFFSETS]
    qpos = np.tile(robot.default_qpos(), (len(cases), 1))
    qpos[:, 2] += 1.0
    qvel = np.zeros((len(cases), model.nv))
    qvel[:, dof] = [v for v, _ in cases]
    ctrl = np.tile(robot.spec.default_pos, (len(cases), 1))
    ctrl[:, k] = qpos[:, qadr] + [off for _, off in cases]
    return k, qpos, qvel, ctrl


def pd_torque(robot, k: int, qpos, qvel, ctrl) -> np.ndarray:
    q, v = qpos[:, robot.qpos_addr[k]], qvel[:, robot.dof_addr[k]]
    return robot.spec.kp[k] * (ctrl[:, k] - q) - robot.spec.kd[k] * v


def step_once(backend, qpos, qvel, ctrl) -> np.ndarray:
    """The actuator forces of one physics step from these states: those of the states themselves."""
    n = len(qpos)
    backend.set_state(torch.arange(n), torch.as_tensor(qpos), torch.as_tensor(qvel))
    backend.step(torch.as_tensor(ctrl, dtype=torch.float32), 1)
    return backend.state().actuator_force.double().cpu().numpy()


# ---------------------------------------------------------------------- DC motor
@pytest.mark.parametrize(("joint", "effort", "vmax"), MOTORS)
def test_dc_motor_torque_follows_the_torque_speed_line(robot, sim, joint, effort, vmax):
    k, qpos, qvel, ctrl = driven_states(robot, sim.model, joint)
    assert robot.spec.effort_limit[k] == effort and robot.spec.velocity_limit[k] == vmax
    force = step_once(MujocoCpuBackend(sim, len(qpos), threads=2), qpos, qvel, ctrl)[:, k]
    v = qvel[:, robot.dof_addr[k]]
    # ctrl is float32 in the backend: the PD torque of the unsaturated cases carries Kp × its rounding
    np.testing.assert_allclose(force, dc_motor_torque(pd_torque(robot, k, qpos, qvel, ctrl), v, effort, vmax),
                               atol=1e-4 * robot.spec.kp[k], rtol=1e-6)
    forward = force[(v == vmax / 2) & (ctrl[:, k] > qpos[:, robot.qpos_addr[k]] + 1)]
    assert forward == pytest.approx(effort / 2)  # e.g. 69.5 N·m for a hip at 10 rad/s, not 139


def test_dc_motor_brakes_with_full_torque_and_cannot_push_past_the_velocity_limit(robot, sim):
    k, qpos, qvel, ctrl = driven_states(robot, sim.model, "left_knee_joint")
    force = step_once(MujocoCpuBackend(sim, len(qpos), threads=2), qpos, qvel, ctrl)[:, k]
    v, push = qvel[:, robot.dof_addr[k]], ctrl[:, k] - qpos[:, robot.qpos_addr[k]]
    braking = (np.sign(push) == -np.sign(v)) & (np.abs(push) > 1)
    assert braking.any() and np.allclose(force[braking], -139.0 * np.sign(v[braking]))
    beyond = np.abs(v) > 20.0  # past the no-load speed every torque opposes the motion
    assert beyond.any() and np.all(force[beyond] * v[beyond] < 0)


def test_clamped_actuator_keeps_the_constant_limit(robot):
    clamped = build_sim_model(robot, actuator="clamped")
    k, qpos, qvel, ctrl = driven_states(robot, clamped.model, "left_hip_pitch_joint")
    force = step_once(MujocoCpuBackend(clamped, len(qpos), threads=2), qpos, qvel, ctrl)[:, k]
    np.testing.assert_allclose(force, np.clip(pd_torque(robot, k, qpos, qvel, ctrl), -139.0, 139.0),
                               atol=1e-4 * robot.spec.kp[k], rtol=1e-6)
    with pytest.raises(ValueError, match="actuator model"):
        build_sim_model(robot, actuator="ideal")


def test_dc_motor_is_the_same_in_mujoco_warp(robot, sim):
    pytest.importorskip("mujoco_warp")
    import warp as wp

    os.environ.setdefault("WARP_CACHE_PATH", str(Path.home() / ".cache" / "ufo" / "warp"))
    wp.config.cpu_compiler_flags = "-march=native"  # as tests/test_sim_backends.py: one kernel cache
    from ufo_core.sim.warp import MujocoWarpBackend

    k, qpos, qvel, ctrl = driven_states(robot, sim.model, "left_hip_pitch_joint")
    force = step_once(MujocoWarpBackend(sim, len(qpos), device="cpu"), qpos, qvel, ctrl)[:, k]
    v = qvel[:, robot.dof_addr[k]]
    np.testing.assert_allclose(force, dc_motor_torque(pd_torque(robot, k, qpos, qvel, ctrl), v, 139.0, 20.0),
                               atol=2e-2, rtol=1e-5)  # float32


# ---------------------------------------------------------------------- friction
def floor_contacts(robot, model: mujoco.MjModel) -> list:
    """The robot standing in its default pose, lowered until its feet touch the floor: the contacts
    between robot geoms and the floor (MuJoCo's own, with their combined parameters)."""
    data = mujoco.MjData(model)
    data.qpos[:] = robot.default_qpos()
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    for _ in range(300):
        mujoco.mj_forward(model, data)
        found = [c for c in data.contact[:data.ncon] if floor in (c.geom1, c.geom2)]
        if len(found) >= 4:
            return found
        data.qpos[2] -= 0.001
    raise AssertionError("the feet never reached the floor")


def test_robot_geoms_have_priority_zero_and_the_feet_meet_the_floor_at_friction_one(robot, sim):
    m = sim.model
    feet = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in foot_bodies(robot)}
    assert np.all(m.geom_priority == 0)
    assert np.any(m.geom_friction[np.isin(m.geom_bodyid, list(feet)), 0] < 1.0)  # Menagerie's 0.6 spheres
    contacts = floor_contacts(robot, m)
    on_feet = [c for c in contacts if {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]} & feet]
    assert len(on_feet) == len(contacts) >= 4
    # max(0.6, floor 1.0) for sliding; the reference's geoms (friction 1) meet its floor (1) at 1 too
    assert all(c.friction[0] == pytest.approx(1.0) and c.friction[1] == pytest.approx(1.0) for c in on_feet)


def test_randomised_friction_is_drawn_per_geom_and_the_contacts_stay_in_one_to_one_and_a_quarter(robot, sim):
    n = 16
    env = HumanoidEnv(robot, config(n, friction=True), sim=sim)
    friction = env.backend.model_field("geom_friction").double().numpy()
    m = sim.model
    robot_geoms = m.geom_bodyid > 0
    draws = friction[:, robot_geoms, 0]
    assert np.all((draws >= 0.5 - 1e-9) & (draws <= 1.25 + 1e-9))
    assert np.mean(draws < 1.0) > 0.4  # most draws are below the floor's friction, which the max hides
    feet = np.isin(m.geom_bodyid, [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in foot_bodies(robot)])
    assert np.all(np.ptp(friction[:, feet, 0], axis=1) > 0)  # one draw per geom, as mjlab's geom_friction
    slides = []
    for w in range(n):
        world = copy.deepcopy(m)
        world.geom_friction[:] = friction[w]
        for c in floor_contacts(robot, world):
            g = c.geom1 if m.geom_bodyid[c.geom1] > 0 else c.geom2
            assert c.friction[0] == pytest.approx(max(friction[w, g, 0], 1.0))
            slides.append(c.friction[0])
    assert min(slides) >= 1.0 - 1e-9 and max(slides) <= 1.25 + 1e-9 and np.ptp(slides) > 0.05


# ---------------------------------------------------------------------- contacts
@pytest.mark.parametrize("style", ["fitted", "capsules"])
def test_contact_dimensions_are_the_references(robot, style):
    m = build_sim_model(robot, colliders=style).model
    colliding = (m.geom_contype | m.geom_conaffinity) > 0
    assert np.all(m.geom_condim[colliding] == 3)  # the MJCF default, kept by the reference's G1 and its entity


def _penetration_rate(model: mujoco.MjModel, robot, path: Path, stride: int) -> float:
    spec = importlib.util.spec_from_file_location("env_parity", ROOT / "benchmarks" / "env_parity.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    table = np.loadtxt(path, delimiter=",", ndmin=2)[::stride]
    qpos = np.tile(robot.default_qpos(), (len(table), 1))
    qpos[:, :3] = table[:, :3]
    quat = table[:, [6, 3, 4, 5]]  # xyzw -> wxyz
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, robot.qpos_addr] = table[:, 7:36]
    return bench.penetration_rate(model, [qpos])["rate"]


def test_default_colliders_are_the_thinner_capsules(robot):
    assert EnvConfig().colliders == "capsules"
    path = LAFAN / "dance2_subject4.csv"
    if not path.is_file():
        pytest.skip(f"no LAFAN1 G1 data under {LAFAN}")
    fitted = _penetration_rate(build_sim_model(robot, colliders="fitted").model, robot, path, 10)
    capsules = _penetration_rate(build_sim_model(robot, colliders="capsules").model, robot, path, 10)
    assert capsules < fitted
