"""HumanoidEnv auxiliary terms and contact forces on G1, each against a hand computation for a built state.

Control runs at the physics rate (one 5 ms substep per step), so the actuator forces and contact forces a
step reports are MuJoCo's at the state the test set. Kinematic terms use an "inert" copy of the model (no
gravity, no contacts, no actuation, no joint friction) in which a state at rest does not move at all.
Truth: the PD law by hand, plain `mujoco.MjData` replicas stepped with `mj_step`, `mj_contactForce` summed
over a body's contacts, `mj_objectVelocity`, and the MJCF's joint ranges.

Contact-dependent terms of a single tilted foot are checked on a copy whose robot geoms collide with the floor
only, so that no other link's contact enters the foot's state; the real training model is used for the
standing checks (it excludes the robot body pairs whose colliders overlap in the default pose).
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv

N_JOINTS = 29
CLIP = 5.0
FEET = ("left_ankle_roll_link", "right_ankle_roll_link")


# ---------------------------------------------------------------------------------------------- helpers


def axis_quat(axis: int, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0], q[1 + axis] = np.cos(angle / 2), np.sin(angle / 2)
    return q


def make_env(robot, sim, n: int = 1) -> HumanoidEnv:
    cfg = EnvConfig(num_envs=n, backend="mujoco", threads=2, control_hz=200.0, noise=ObservationNoise(enabled=False),
                    domain_rand=DomainRandomization.off())
    env = HumanoidEnv(robot, cfg, sim=sim)
    env.reset()
    return env


def put(env: HumanoidEnv, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
    qvel = np.zeros(env.sim.model.nv) if qvel is None else qvel
    env.backend.set_state(torch.tensor([0]), torch.as_tensor(qpos[None], dtype=torch.float64),
                          torch.as_tensor(qvel[None], dtype=torch.float64))


def ctrl_of(robot, action: np.ndarray) -> np.ndarray:
    """PD targets by hand: q* = q_default + s · clip · clamp(a, -1, 1)."""
    return robot.spec.default_pos + robot.spec.action_scale * CLIP * np.clip(action, -1.0, 1.0)


def replica(model, qpos, qvel, ctrl) -> mujoco.MjData:
    """Plain MuJoCo, one mj_step: its contacts and actuator forces are those at (qpos, qvel)."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_step(model, d)
    return d


def body_id(model, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def contact_force_on(model, d: mujoco.MjData, body: int, *, floor_only: bool = False) -> np.ndarray:
    """World-frame net contact force that the rest of the world exerts on `body`, from mj_contactForce."""
    total, f = np.zeros(3), np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if body not in (b1, b2) or (floor_only and 0 not in (b1, b2)):
            continue
        mujoco.mj_contactForce(model, d, i, f)
        on_geom2 = c.frame.reshape(3, 3).T @ f[:3]  # the contact normal points from geom1 to geom2
        total += on_geom2 if b2 == body else -on_geom2
    return total


def geoms_of(model, body: int) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]


def place(model, qpos: np.ndarray, bodies, penetration: float) -> np.ndarray:
    """Shift the root vertically so the lowest collision geom of `bodies` sinks `penetration` into the floor."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    fromto = np.zeros(6)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    lowest = min(mujoco.mj_geomDistance(model, d, floor, g, 1.0, fromto)
                 for b in bodies for g in geoms_of(model, body_id(model, b)))
    out = qpos.copy()
    out[2] -= lowest + penetration
    return out


def gravity_xy_in_body(d: mujoco.MjData, body: int) -> float:
    """|| xy of R^T (0, 0, -1) || = || (R[2, 0], R[2, 1]) ||."""
    R = d.xmat[body].reshape(3, 3)
    return float(np.hypot(R[2, 0], R[2, 1]))


def yaw_of(d: mujoco.MjData, body: int) -> float:
    R = d.xmat[body].reshape(3, 3)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def kinematics(model, qpos) -> mujoco.MjData:
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    return d


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def inert_sim(sim):
    model = copy.deepcopy(sim.model)
    model.opt.gravity[:] = 0.0
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION  # no actuator force, whatever its model
    model.dof_frictionloss[:] = 0.0
    return dataclasses.replace(sim, model=model)


@pytest.fixture(scope="module")
def floor_only_sim(sim):
    """The training model with robot-robot collisions masked off (robot geoms collide with the floor only)."""
    model = copy.deepcopy(sim.model)
    on_robot = model.geom_bodyid > 0
    model.geom_contype[on_robot], model.geom_conaffinity[on_robot] = 2, 1
    model.geom_contype[~on_robot], model.geom_conaffinity[~on_robot] = 1, 2
    return dataclasses.replace(sim, model=model)


@pytest.fixture(scope="module")
def inert_env(robot, inert_sim):
    return make_env(robot, inert_sim)


@pytest.fixture(scope="module")
def env(robot, sim):
    return make_env(robot, sim)


@pytest.fixture(scope="module")
def floor_env(robot, floor_only_sim):
    return make_env(robot, floor_only_sim)


def joint(robot, name: str) -> int:
    return robot.spec.joint_names.index(name)


def in_air(robot, z: float = 1.5) -> np.ndarray:
    qpos = robot.default_qpos()
    qpos[2] = z
    return qpos


def hold_action(robot, qpos: np.ndarray) -> np.ndarray:
    """The action whose PD target is the current joint position (where reachable)."""
    return np.clip((qpos[robot.qpos_addr] - robot.spec.default_pos) / (robot.spec.action_scale * CLIP), -1, 1)


# ---------------------------------------------------------------------------------------------- torques


def test_torques_follow_the_pd_law_and_mujoco(robot, sim, env):
    spec = robot.spec
    qpos, qvel = in_air(robot), np.zeros(sim.model.nv)
    knee, wrist = joint(robot, "left_knee_joint"), joint(robot, "right_wrist_pitch_joint")
    qpos[robot.qpos_addr[knee]] += 1.5
    qpos[robot.qpos_addr[wrist]] -= 0.3
    rng = np.random.default_rng(1)
    qvel[robot.dof_addr] = rng.uniform(-1.0, 1.0, N_JOINTS)
    action = rng.uniform(-0.5, 0.5, N_JOINTS)
    action[knee] = -0.3  # target 0.53 rad below the default, knee 1.5 above: Kp·2.03 ≈ 201 N·m > 139, saturates
    put(env, qpos, qvel)
    result = env.step(torch.as_tensor(action[None], dtype=torch.float32))
    q, qd = qpos[robot.qpos_addr], qvel[robot.dof_addr]
    tau = np.clip(spec.kp * (ctrl_of(robot, action) - q) - spec.kd * qd, -spec.effort_limit, spec.effort_limit)
    assert tau[knee] == -spec.effort_limit[knee]
    d = replica(sim.model, qpos, qvel, ctrl_of(robot, action))
    np.testing.assert_allclose(d.actuator_force, tau, atol=1e-9)
    np.testing.assert_allclose(env.backend.state().actuator_force[0].double().numpy(), tau, atol=2e-4, rtol=1e-6)
    np.testing.assert_allclose(result.aux["torques"].item(), np.sum(d.actuator_force ** 2), rtol=1e-5)
    excess = np.clip(np.abs(tau) - 0.95 * spec.effort_limit, 0.0, None)
    assert excess[knee] == pytest.approx(0.05 * 139.0) and np.count_nonzero(excess) == 1
    np.testing.assert_allclose(result.aux["limits_torque"].item(), excess.sum(), rtol=1e-4)


def test_action_rate_from_two_known_actions(robot, inert_env):
    put(inert_env, in_air(robot))
    inert_env.last_action.zero_()
    a1 = np.linspace(-0.5, 0.5, N_JOINTS)
    a2 = a1.copy()
    a2[0], a2[1], a2[2] = 3.0, -2.0, 0.9  # clamped to ±1 before the clip scale
    r1 = inert_env.step(torch.as_tensor(a1[None], dtype=torch.float32))
    r2 = inert_env.step(torch.as_tensor(a2[None], dtype=torch.float32))
    assert r1.aux["action_rate"].item() == pytest.approx(np.sum((CLIP * a1) ** 2), rel=1e-5)
    expected = CLIP ** 2 * ((1.0 - a1[0]) ** 2 + (-1.0 - a1[1]) ** 2 + (0.9 - a1[2]) ** 2)
    assert r2.aux["action_rate"].item() == pytest.approx(expected, rel=1e-5)


# ---------------------------------------------------------------------------------------------- joint limits


def test_limits_dof_pos_beyond_soft_limits(robot, inert_sim, inert_env):
    m = inert_sim.model
    qpos = in_air(robot)
    put(inert_env, qpos)
    assert inert_env.step(torch.as_tensor(hold_action(robot, qpos)[None], dtype=torch.float32)).aux[
        "limits_dof_pos"].item() == 0.0  # the default pose is inside every soft limit

    def soft(name: str) -> tuple[float, float]:
        lo, hi = m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        return centre - 0.95 * half, centre + 0.95 * half

    knee, hip_roll = joint(robot, "left_knee_joint"), joint(robot, "left_hip_roll_joint")
    qpos[robot.qpos_addr[knee]] = soft("left_knee_joint")[1] + 0.01
    qpos[robot.qpos_addr[hip_roll]] = soft("left_hip_roll_joint")[0] - 0.02
    assert soft("left_knee_joint")[1] == pytest.approx(2.8798 - 0.05 * (2.8798 + 0.087267) / 2)
    put(inert_env, qpos)
    result = inert_env.step(torch.as_tensor(hold_action(robot, qpos)[None], dtype=torch.float32))
    np.testing.assert_allclose(inert_env.backend.state().qpos[0].double().numpy(), qpos, atol=1e-6)  # at rest
    assert result.aux["limits_dof_pos"].item() == pytest.approx(0.03, abs=2e-6)


def test_limits_dof_vel_beyond_soft_limits_clipped_at_one(robot, inert_sim, inert_env):
    spec, m = robot.spec, inert_sim.model
    wrist, elbow = joint(robot, "left_wrist_yaw_joint"), joint(robot, "right_elbow_joint")
    qpos, qvel = in_air(robot), np.zeros(m.nv)
    qvel[robot.dof_addr[wrist]] = 0.95 * spec.velocity_limit[wrist] + 0.3
    qvel[robot.dof_addr[elbow]] = -(0.95 * spec.velocity_limit[elbow] + 5.0)  # excess > 1, counted as 1
    put(inert_env, qpos, qvel)
    action = hold_action(robot, qpos)
    result = inert_env.step(torch.as_tensor(action[None], dtype=torch.float32))
    d = replica(m, qpos, qvel, ctrl_of(robot, action))  # the velocities after the substep
    excess = np.abs(d.qvel[robot.dof_addr]) - 0.95 * spec.velocity_limit
    assert excess[elbow] > 1.5  # the free-floating arm's own dynamics slow the elbow a little in 5 ms
    expected = np.clip(excess, 0.0, 1.0).sum()
    assert result.aux["limits_dof_vel"].item() == pytest.approx(expected, abs=1e-4)
    assert expected == pytest.approx(1.3, abs=0.02)


def test_ankle_roll_squares(robot, inert_env):
    qpos = in_air(robot)
    qpos[robot.qpos_addr[joint(robot, "left_ankle_roll_joint")]] = 0.1
    qpos[robot.qpos_addr[joint(robot, "right_ankle_roll_joint")]] = -0.2
    put(inert_env, qpos)
    result = inert_env.step(torch.as_tensor(hold_action(robot, qpos)[None], dtype=torch.float32))
    assert result.aux["ankle_roll"].item() == pytest.approx(0.1 ** 2 + 0.2 ** 2, abs=1e-6)


# ---------------------------------------------------------------------------------------------- feet


def test_feet_heading_alignment_for_known_foot_yaw(robot, inert_sim, inert_env):
    m = inert_sim.model
    qpos = in_air(robot)
    qpos[3:7] = axis_quat(2, 3.0)  # root yaw near +π: foot yaws wrap around
    put(inert_env, qpos)
    aligned = inert_env.step(torch.as_tensor(hold_action(robot, qpos)[None], dtype=torch.float32))
    assert aligned.aux["feet_heading_alignment"].item() < 1e-5
    qpos[robot.qpos_addr[joint(robot, "left_hip_yaw_joint")]] = 0.4
    qpos[robot.qpos_addr[joint(robot, "right_hip_yaw_joint")]] = -0.25
    put(inert_env, qpos)
    result = inert_env.step(torch.as_tensor(hold_action(robot, qpos)[None], dtype=torch.float32))
    d = kinematics(m, qpos)
    root = yaw_of(d, 1)
    feet = [yaw_of(d, body_id(m, f)) for f in FEET]
    assert feet[0] < 0 < root  # the left foot's yaw wrapped past π
    expected = sum(abs((f - root + np.pi) % (2 * np.pi) - np.pi) for f in feet)
    assert result.aux["feet_heading_alignment"].item() == pytest.approx(expected, abs=1e-5)
    assert expected == pytest.approx(0.65, abs=0.04)  # the hip yaw angles, up to the hip axes' tilt


def standing(robot, sim, penetration: float = 1e-3) -> np.ndarray:
    return place(sim.model, robot.default_qpos(), FEET, penetration)


def feet_terms(robot, sim, qpos, qvel, action) -> tuple[float, float]:
    """feet_ori and slippage by hand, from a plain-MuJoCo replica of the step."""
    m = sim.model
    d = replica(m, qpos, qvel, ctrl_of(robot, action))
    in_contact = {f: np.linalg.norm(contact_force_on(m, d, body_id(m, f))) > 1.0 for f in FEET}  # pre-step
    mujoco.mj_forward(m, d)  # poses and velocities at the new state
    ori = slip = 0.0
    res = np.zeros(6)
    for f in FEET:
        b = body_id(m, f)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)
        ori += gravity_xy_in_body(d, b) * in_contact[f]
        slip += np.linalg.norm(res[3:]) * in_contact[f]
    return ori, slip


def test_feet_ori_zero_for_flat_feet(robot, sim, env):
    qpos = standing(robot, sim)
    put(env, qpos)
    action = np.zeros(N_JOINTS)
    result = env.step(torch.zeros(1, N_JOINTS))
    ori, _ = feet_terms(robot, sim, qpos, np.zeros(sim.model.nv), action)
    d = kinematics(sim.model, qpos)
    assert all(gravity_xy_in_body(d, body_id(sim.model, f)) < 1e-6 for f in FEET)  # flat at the default pose
    assert result.aux["feet_ori"].item() == pytest.approx(ori, abs=1e-5)
    assert result.aux["feet_ori"].item() < 1e-3
    assert (result.contact_force[0, :2].norm(dim=-1) > 1.0).all()  # both feet in contact


def test_feet_ori_for_a_tilted_foot_in_contact(robot, floor_only_sim, floor_env):
    sim, env = floor_only_sim, floor_env
    m = sim.model
    qpos = robot.default_qpos()
    qpos[robot.qpos_addr[joint(robot, "left_ankle_roll_joint")]] = 0.15
    qpos[robot.qpos_addr[joint(robot, "left_ankle_pitch_joint")]] += 0.1
    qpos = place(m, qpos, FEET[:1], 1e-3)
    d = kinematics(m, qpos)
    tilt = gravity_xy_in_body(d, body_id(m, FEET[0]))
    assert tilt == pytest.approx(np.hypot(np.sin(0.1) * np.cos(0.15), np.sin(0.15)), abs=0.02)
    action = hold_action(robot, qpos)  # hold the tilt: a zero action would flatten the foot off the floor
    put(env, qpos)
    result = env.step(torch.as_tensor(action[None], dtype=torch.float32))
    ori, _ = feet_terms(robot, sim, qpos, np.zeros(m.nv), action)
    left, right = result.contact_force[0, :2].norm(dim=-1)
    assert left > 1.0 and right <= 1.0  # only the tilted foot touches
    assert result.aux["feet_ori"].item() == pytest.approx(ori, abs=1e-5)
    assert result.aux["feet_ori"].item() == pytest.approx(tilt, abs=2e-3)


def test_slippage_zero_when_still_and_foot_speed_when_sliding(robot, floor_only_sim, floor_env):
    sim, env = floor_only_sim, floor_env
    m = sim.model
    qpos, qvel = standing(robot, sim), np.zeros(m.nv)
    put(env, qpos, qvel)
    still = env.step(torch.zeros(1, N_JOINTS)).aux["slippage"].item()
    _, expected = feet_terms(robot, sim, qpos, qvel, np.zeros(N_JOINTS))
    assert still == pytest.approx(expected, abs=1e-4)
    assert still < 0.05  # m/s over both feet, one 5 ms substep after a placement at rest (measured 0.024)
    qvel[0] = 0.5  # the whole robot slides forward at 0.5 m/s with both feet on the floor
    put(env, qpos, qvel)
    sliding = env.step(torch.zeros(1, N_JOINTS)).aux["slippage"].item()
    _, expected = feet_terms(robot, sim, qpos, qvel, np.zeros(N_JOINTS))
    assert sliding == pytest.approx(expected, abs=1e-4)
    assert 0.3 < sliding < 1.0 and sliding > 10 * still  # ≤ 2 × 0.5 m/s; friction brakes the feet (measured 0.6)


# ---------------------------------------------------------------------------------------------- contacts


def sitting(robot, sim) -> np.ndarray:
    """Upright, legs straight out in front (hip pitch -90°), the pelvis 2 mm into the floor."""
    qpos = robot.default_qpos()
    for side in ("left", "right"):
        qpos[robot.qpos_addr[joint(robot, f"{side}_hip_pitch_joint")]] = -np.pi / 2
        qpos[robot.qpos_addr[joint(robot, f"{side}_knee_joint")]] = 0.0
        qpos[robot.qpos_addr[joint(robot, f"{side}_ankle_pitch_joint")]] = 0.0
    return place(sim.model, qpos, ["pelvis"], 2e-3)


def test_undesired_contact_when_the_pelvis_is_on_the_floor(robot, floor_only_sim, floor_env):
    m = floor_only_sim.model
    qpos = sitting(robot, floor_only_sim)
    put(floor_env, qpos)
    result = floor_env.step(torch.zeros(1, N_JOINTS))
    d = replica(m, qpos, np.zeros(m.nv), ctrl_of(robot, np.zeros(N_JOINTS)))
    assert np.linalg.norm(contact_force_on(m, d, body_id(m, "pelvis"), floor_only=True)) > 100.0
    slot = floor_only_sim.contact_slot("pelvis")
    assert result.contact_force[0, slot].norm() > 100.0
    assert result.aux["undesired_contact"].item() == 1.0


def test_undesired_contact_zero_when_standing_without_self_collisions(robot, floor_only_sim, floor_env):
    put(floor_env, standing(robot, floor_only_sim))
    result = floor_env.step(torch.zeros(1, N_JOINTS))
    assert (result.contact_force[0, :2].norm(dim=-1) > 1.0).all()
    assert result.aux["undesired_contact"].item() == 0.0


def test_undesired_contact_zero_when_standing(robot, sim, env):
    put(env, standing(robot, sim))
    result = env.step(torch.zeros(1, N_JOINTS))
    d = replica(sim.model, standing(robot, sim), np.zeros(sim.model.nv), ctrl_of(robot, np.zeros(N_JOINTS)))
    for name in robot.spec.undesired_contact_bodies:  # no undesired body touches the floor
        assert np.linalg.norm(contact_force_on(sim.model, d, body_id(sim.model, name), floor_only=True)) == 0.0
    assert result.aux["undesired_contact"].item() == 0.0


def test_feet_contact_force_matches_mujoco_and_carries_the_weight(robot, sim, env):
    m = sim.model
    weight = mujoco.mj_getTotalmass(m) * np.linalg.norm(m.opt.gravity)
    qpos = standing(robot, sim)
    put(env, qpos)
    forces = [env.step(torch.zeros(1, N_JOINTS)).contact_force[0, :2].double().numpy()]
    d = replica(m, qpos, np.zeros(m.nv), ctrl_of(robot, np.zeros(N_JOINTS)))
    for k, f in enumerate(FEET):  # the sensor's magnitude is the net contact force on the foot
        on_foot = contact_force_on(m, d, body_id(m, f))
        np.testing.assert_allclose(np.abs(forces[0][k]), np.abs(on_foot), rtol=1e-4, atol=1e-3)
    for _ in range(19):
        forces.append(env.step(torch.zeros(1, N_JOINTS)).contact_force[0, :2].double().numpy())
    vertical = np.abs(np.array(forces)[:, :, 2].sum(axis=1))  # both feet, 20 substeps (0.1 s)
    assert vertical.mean() == pytest.approx(weight, rel=0.15)


def test_feet_contact_force_points_up_when_standing(robot, sim, env):
    m = sim.model
    qpos = standing(robot, sim)
    put(env, qpos)
    force = env.step(torch.zeros(1, N_JOINTS)).contact_force[0, :2].double().numpy()
    d = replica(m, qpos, np.zeros(m.nv), ctrl_of(robot, np.zeros(N_JOINTS)))
    for k, f in enumerate(FEET):
        on_foot = contact_force_on(m, d, body_id(m, f))
        assert on_foot[2] > 0
        np.testing.assert_allclose(force[k], on_foot, rtol=1e-4, atol=1e-3)
