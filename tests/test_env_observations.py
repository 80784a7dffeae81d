"""HumanoidEnv observations on G1, checked against hand computations and MuJoCo itself.

Truth comes from outside the env's torch code path: rotation matrices from `mujoco.mju_quat2Mat`, body poses
from a plain `mujoco.MjData` after `mj_forward`, body velocities from `mujoco.mj_objectVelocity`, and the
extended head's velocity from a finite difference of two kinematic states.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from ufo_core import rotations
from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.env.motion_states import MotionStates
from ufo_core.motion.library import MotionLibrary

N_JOINTS = 29
N_BODIES = 31  # 30 MJCF bodies + the extended head
HEAD_OFFSET = np.array([0.0, 0.0, 0.35])
TORSO = 16  # MuJoCo body id of torso_link, the head's parent (checked in test_model_body_ids)
# privileged_state layout: root height, local positions (B-1), 6D orientations (B), lin vel (B), ang vel (B)
POS0 = 1
ORI0 = POS0 + 3 * (N_BODIES - 1)
LIN0 = ORI0 + 6 * N_BODIES
ANG0 = LIN0 + 3 * N_BODIES
# history_actor layout (H = 4): sorted keys, each block H x dim, newest first
H = 4
HISTORY_BLOCKS = {"actions": N_JOINTS, "base_ang_vel": 3, "dof_pos": N_JOINTS, "dof_vel": N_JOINTS,
                  "projected_gravity": 3}


# ---------------------------------------------------------------------------------------------- helpers


def quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return out


def axis_quat(axis: int, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0], q[1 + axis] = np.cos(angle / 2), np.sin(angle / 2)
    return q


def rpy_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return quat_mul(axis_quat(2, yaw), quat_mul(axis_quat(1, pitch), axis_quat(0, roll)))


def quat_mat(q) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def config(n: int, **kw) -> EnvConfig:
    return EnvConfig(num_envs=n, backend="mujoco", threads=2, noise=ObservationNoise(enabled=False),
                     domain_rand=DomainRandomization.off(), **kw)


def observe(env: HumanoidEnv) -> dict[str, torch.Tensor]:
    """The env's observation of the backend's current state, without touching its history."""
    return env.observe()


def set_worlds(env: HumanoidEnv, qpos: np.ndarray, qvel: np.ndarray) -> None:
    ids = torch.arange(qpos.shape[0])
    env.backend.set_state(ids, torch.as_tensor(qpos, dtype=torch.float64), torch.as_tensor(qvel, dtype=torch.float64))


def mj_data(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> mujoco.MjData:
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, d)
    return d


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def env2(robot, sim) -> HumanoidEnv:
    return HumanoidEnv(robot, config(2), sim=sim)


@pytest.fixture(scope="module")
def known_state(robot, sim):
    """A state with a rolled, pitched and yawed root, known joint offsets and nonzero velocities."""
    m = sim.model
    qpos = robot.default_qpos()
    qpos[:3] = (0.4, -0.7, 0.93)
    qpos[3:7] = rpy_quat(0.3, -0.2, 2.5)
    j = np.arange(N_JOINTS)
    offsets = 0.01 * (j + 1) * (-1.0) ** j
    qpos[robot.qpos_addr] += offsets
    qvel = np.zeros(m.nv)
    qvel[:3] = (0.3, -0.1, 0.2)  # world frame
    qvel[3:6] = (0.5, -1.0, 1.5)  # root frame
    qvel[robot.dof_addr] = 0.5 * np.sin(j + 1.0)
    return qpos, qvel, offsets


@pytest.fixture(scope="module")
def known_obs(env2, known_state):
    qpos, qvel, _ = known_state
    set_worlds(env2, np.stack([qpos, qpos]), np.stack([qvel, qvel]))
    return {k: v[0].double().numpy() for k, v in observe(env2).items()}


@pytest.fixture(scope="module")
def known_truth(sim, known_state):
    qpos, qvel, _ = known_state
    d = mj_data(sim.model, qpos, qvel)
    root_R = d.xmat[1].reshape(3, 3)
    heading = rot_z(np.arctan2(root_R[1, 0], root_R[0, 0]))
    return d, heading


# ---------------------------------------------------------------------------------------------- dims


def test_model_body_ids(sim, robot):
    assert sim.model.nbody == 31 and sim.model.body(TORSO).name == "torso_link"
    assert robot.body_names[-1] == "head_link" and len(robot.body_names) == N_BODIES


def test_observation_dims_for_g1(env2):
    assert env2.observation_dims == {"state": 64, "last_action": 29, "history_actor": 372, "privileged_state": 463}
    obs = env2.reset()
    assert {k: tuple(v.shape) for k, v in obs.items()} == {
        "state": (2, 64), "last_action": (2, 29), "history_actor": (2, 372), "privileged_state": (2, 463)}
    assert all(v.dtype == torch.float32 for v in obs.values())


def test_history_dim_follows_history_length(robot, sim):
    env = HumanoidEnv(robot, config(1, history_length=2), sim=sim)
    assert env.observation_dims["history_actor"] == 2 * (3 * 29 + 6)
    assert env.reset()["history_actor"].shape == (1, 186)


# ---------------------------------------------------------------------------------------------- proprioception


def test_projected_gravity_is_world_down_in_root_frame(known_obs, known_state):
    qpos, _, _ = known_state
    expected = quat_mat(qpos[3:7]).T @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(known_obs["state"][58:61], expected, atol=1e-6)
    # hand check of the matrix: R = Rz(2.5) Ry(-0.2) Rx(0.3), so R^T (0, 0, -1) = -(third row of R)
    r, p = 0.3, -0.2
    np.testing.assert_allclose(expected, [np.sin(p), -np.cos(p) * np.sin(r), -np.cos(p) * np.cos(r)], atol=1e-12)


def test_state_joint_terms_and_scaled_angular_velocity(known_obs, known_state):
    _, _, offsets = known_state
    state = known_obs["state"]
    np.testing.assert_allclose(state[:29], offsets, atol=1e-6)  # q - default (no pose offset: DR off)
    np.testing.assert_allclose(state[29:58], 0.5 * np.sin(np.arange(29) + 1.0), atol=1e-6)
    np.testing.assert_allclose(state[-3:], 0.25 * np.array([0.5, -1.0, 1.5]), atol=1e-6)


def test_state_subtracts_the_default_pose_offset(robot, sim, known_state):
    dr = DomainRandomization.off().model_copy(update={"default_pose_offset": True})
    env = HumanoidEnv(robot, config(1).model_copy(update={"domain_rand": dr}), sim=sim)
    env.reset()
    qpos, qvel, offsets = known_state
    set_worlds(env, qpos[None], qvel[None])
    delta = env.pose_offset[0].double().numpy()
    assert np.all(np.abs(delta) <= 0.02) and np.any(delta != 0)
    np.testing.assert_allclose(observe(env)["state"][0, :29].double().numpy(), offsets - delta, atol=1e-6)


# ---------------------------------------------------------------------------------------------- privileged


def test_privileged_root_height_and_local_body_positions(known_obs, known_truth, known_state):
    d, heading = known_truth
    qpos, _, _ = known_state
    priv = known_obs["privileged_state"]
    assert priv.shape == (463,)
    np.testing.assert_allclose(priv[0], qpos[2], atol=1e-6)
    torso = TORSO
    head = d.xpos[torso] + d.xmat[torso].reshape(3, 3) @ HEAD_OFFSET
    world = np.concatenate([d.xpos[2:], head[None]])  # bodies after the root, then the extended head
    expected = (world - d.xpos[1]) @ heading  # rows: heading^T (p_b - p_root)
    np.testing.assert_allclose(priv[POS0:ORI0].reshape(30, 3), expected, atol=2e-6)


def test_privileged_orientations_are_two_columns_in_heading_frame(known_obs, known_truth):
    d, heading = known_truth
    ori = known_obs["privileged_state"][ORI0:LIN0].reshape(N_BODIES, 6)
    mats = [d.xmat[b].reshape(3, 3) for b in range(1, 31)] + [d.xmat[TORSO].reshape(3, 3)]  # head: torso's frame
    for b, R in enumerate(mats):
        local = heading.T @ R
        np.testing.assert_allclose(ori[b], np.concatenate([local[:, 0], local[:, 2]]), atol=2e-6, err_msg=str(b))
    # the root: heading^T R_root = Ry(pitch) Rx(roll) for R_root = Rz(yaw) Ry(pitch) Rx(roll)
    r, p = 0.3, -0.2
    tilt = quat_mat(quat_mul(axis_quat(1, p), axis_quat(0, r)))
    np.testing.assert_allclose(ori[0], np.concatenate([tilt[:, 0], tilt[:, 2]]), atol=2e-6)


def test_privileged_velocities_match_mj_object_velocity(known_obs, known_truth, sim):
    d, heading = known_truth
    priv = known_obs["privileged_state"]
    lin = priv[LIN0:ANG0].reshape(N_BODIES, 3)
    ang = priv[ANG0:].reshape(N_BODIES, 3)
    res = np.zeros(6)
    for b in range(1, 31):
        mujoco.mj_objectVelocity(sim.model, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # world frame, body origin
        np.testing.assert_allclose(ang[b - 1], heading.T @ res[:3], atol=5e-5, err_msg=f"body {b}")
        np.testing.assert_allclose(lin[b - 1], heading.T @ res[3:], atol=5e-5, err_msg=f"body {b}")
    # the root's own velocity: qvel[:3] is world-frame linear, qvel[3:6] the root-frame angular velocity
    np.testing.assert_allclose(lin[0], heading.T @ d.qvel[:3], atol=1e-5)
    np.testing.assert_allclose(ang[0], heading.T @ d.xmat[1].reshape(3, 3) @ d.qvel[3:6], atol=1e-5)


def test_extended_head_pose_and_velocity(known_obs, known_truth, known_state, sim):
    d, heading = known_truth
    qpos, qvel, _ = known_state
    m, torso = sim.model, TORSO
    priv = known_obs["privileged_state"]
    R_t = d.xmat[torso].reshape(3, 3)
    arm = R_t @ HEAD_OFFSET
    np.testing.assert_allclose(priv[POS0 + 3 * 29:ORI0], heading.T @ (d.xpos[torso] + arm - d.xpos[1]), atol=2e-6)
    # rigid-point velocity v + ω × r ...
    res = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, torso, res, 0)
    rigid = res[3:] + np.cross(res[:3], arm)
    # ... equals the finite difference of the head point over two kinematic states h apart
    h = 1e-6
    points = []
    for sign in (-1.0, 1.0):
        q = qpos.copy()
        mujoco.mj_integratePos(m, q, qvel, sign * h)
        dk = mujoco.MjData(m)
        dk.qpos[:] = q
        mujoco.mj_kinematics(m, dk)
        points.append(dk.xpos[torso] + dk.xmat[torso].reshape(3, 3) @ HEAD_OFFSET)
    fd = (points[1] - points[0]) / (2 * h)
    np.testing.assert_allclose(rigid, fd, atol=1e-6)
    np.testing.assert_allclose(priv[ANG0 - 3:ANG0], heading.T @ fd, atol=5e-5)
    np.testing.assert_allclose(priv[-3:], heading.T @ res[:3], atol=5e-5)  # head spins with the torso
    assert np.linalg.norm(fd - res[3:]) > 0.05  # the lever arm matters for this state


def test_privileged_state_invariant_to_world_yaw_and_translation(env2, known_state):
    qpos, qvel, _ = known_state
    alpha, shift = 1.1, np.array([3.0, -2.0, 0.0])
    qpos2, qvel2 = qpos.copy(), qvel.copy()
    qpos2[:3] = rot_z(alpha) @ qpos[:3] + shift
    qpos2[3:7] = quat_mul(axis_quat(2, alpha), qpos[3:7])
    qvel2[:3] = rot_z(alpha) @ qvel[:3]  # world-frame linear velocity turns, root-frame angular does not
    set_worlds(env2, np.stack([qpos, qpos2]), np.stack([qvel, qvel2]))
    obs = observe(env2)
    a, b = obs["privileged_state"]
    assert not torch.equal(env2.backend.state().body_pos[0], env2.backend.state().body_pos[1])
    torch.testing.assert_close(a, b, atol=2e-5, rtol=0)
    torch.testing.assert_close(obs["state"][0], obs["state"][1], atol=1e-6, rtol=0)


# ---------------------------------------------------------------------------------------------- history


def history_blocks(history: torch.Tensor) -> dict[str, torch.Tensor]:
    out, start = {}, 0
    for key, dim in HISTORY_BLOCKS.items():
        out[key] = history[..., start:start + H * dim].reshape(*history.shape[:-1], H, dim)
        start += H * dim
    assert start == history.shape[-1]
    return out


def state_parts(state: torch.Tensor) -> dict[str, torch.Tensor]:
    return {"dof_pos": state[..., :29], "dof_vel": state[..., 29:58], "projected_gravity": state[..., 58:61],
            "base_ang_vel": state[..., 61:64]}


def test_history_holds_previous_values_newest_first(robot, sim):
    env = HumanoidEnv(robot, config(1), sim=sim)
    obs = [env.reset()]
    assert torch.count_nonzero(obs[0]["history_actor"]) == 0
    rng = np.random.default_rng(0)
    actions = [torch.as_tensor(rng.uniform(-0.1, 0.1, (1, 29)), dtype=torch.float32) for _ in range(6)]
    for a in actions:
        obs.append(env.step(a).obs)
    processed = [torch.zeros(1, 29)] + [5.0 * a for a in actions]  # ã = clip · a, clip = 5
    for k in range(1, len(obs)):
        torch.testing.assert_close(obs[k]["last_action"], processed[k], atol=1e-6, rtol=0)
        blocks = history_blocks(obs[k]["history_actor"])
        for i in range(H):
            prev = k - 1 - i  # newest first: entry i is the observation i + 1 steps back
            if prev < 0:
                for key in HISTORY_BLOCKS:
                    assert torch.count_nonzero(blocks[key][:, i]) == 0, (k, i, key)
                continue
            torch.testing.assert_close(blocks["actions"][:, i], processed[prev], atol=1e-6, rtol=0)
            for key, value in state_parts(obs[prev]["state"]).items():
                torch.testing.assert_close(blocks[key][:, i], value, atol=0, rtol=0, msg=f"{k} {i} {key}")


def test_history_zeroed_for_reset_worlds_only(robot, sim):
    env = HumanoidEnv(robot, config(2), sim=sim)
    env.reset()
    for _ in range(3):
        env.step(torch.full((2, 29), 0.05))
    obs = env.reset(torch.tensor([1]))
    assert torch.count_nonzero(obs["history_actor"][1]) == 0
    assert torch.count_nonzero(obs["history_actor"][0]) > 0
    assert torch.count_nonzero(obs["last_action"][1]) == 0


def test_history_after_auto_reset_matches_history_after_reset(robot, sim):
    env = HumanoidEnv(robot, config(1, episode_s=0.06), sim=sim)  # 3 control steps
    first = env.reset()
    after_reset = history_blocks(env.step(torch.zeros(1, 29)).obs["history_actor"])
    for key, value in state_parts(first["state"]).items():
        torch.testing.assert_close(after_reset[key][:, 0], value, atol=0, rtol=0)  # the explicit-reset path
    env.step(torch.zeros(1, 29))
    result = env.step(torch.zeros(1, 29))
    assert bool(result.truncated[0])
    fresh = result.obs
    blocks = history_blocks(env.step(torch.zeros(1, 29)).obs["history_actor"])
    for key, value in state_parts(fresh["state"]).items():
        torch.testing.assert_close(blocks[key][:, 0], value, atol=0, rtol=0, msg=key)


# ---------------------------------------------------------------------------------------------- reference


@pytest.fixture(scope="module")
def synthetic(robot):
    return MotionLibrary.synthetic(robot)


def unsmoothed(m: MotionStates, dt: float) -> MotionStates:
    """`m` with its root and body velocities replaced by plain central differences of its own poses, clip by
    clip (joint velocities are unsmoothed already). The library smooths root and body velocities (σ = 2
    source frames, as the reference; tested in test_motion_velocity.py), which the simulator's J(q)·q̇ of
    unsmoothed joint velocities is not: tests of the observation and state plumbing compare like with like."""
    parts: dict[str, list[np.ndarray]] = {"root_lin_vel": [], "root_ang_vel": [], "body_lin_vel": [],
                                          "body_ang_vel": []}
    for start, length in zip(m.start.tolist(), m.length.tolist(), strict=True):
        frames = slice(start, start + length)
        root_pos, root_quat = m.root_pos[frames].double().numpy(), m.root_quat[frames].double().numpy()
        body_pos, body_quat = m.body_pos[frames].double().numpy(), m.body_quat[frames].double().numpy()
        parts["root_lin_vel"].append(np.gradient(root_pos, dt, axis=0))
        parts["root_ang_vel"].append(rotations.angular_velocity(root_quat, dt))
        parts["body_lin_vel"].append(np.gradient(body_pos, dt, axis=0))
        parts["body_ang_vel"].append(np.stack([rotations.angular_velocity(body_quat[:, b], dt)
                                               for b in range(body_quat.shape[1])], axis=1))
    return dataclasses.replace(m, **{k: torch.as_tensor(np.concatenate(v), dtype=torch.float32)
                                     for k, v in parts.items()})


def test_reference_observations_match_env_after_reset_to_the_frame(robot, sim, synthetic):
    env = HumanoidEnv(robot, config(24, lie_down_prob=0.0, seed=5), synthetic, sim=sim)
    env.motions = unsmoothed(env.motions, env.dt)
    obs = env.reset()
    state = env.backend.state()
    m = env.motions
    # find each world's motion frame: its joint positions and root position are copied exactly
    key = torch.cat([m.root_pos, m.joint_pos], dim=-1)
    world = torch.cat([state.qpos[:, :3], state.qpos[:, env.qpos_addr]], dim=-1)
    dist = (world[:, None] - key[None]).abs().amax(dim=-1)
    flat = dist.argmin(dim=1)
    assert torch.all(dist.min(dim=1).values == 0)
    speed = m.body_lin_vel[flat].norm(dim=-1).max(dim=-1).values
    assert speed.max() > 0.1  # some of the frames are moving
    ref = env.reference_observations(flat)
    assert set(ref) == {"state", "last_action", "privileged_state"}
    torch.testing.assert_close(ref["last_action"], obs["last_action"], atol=0, rtol=0)
    torch.testing.assert_close(ref["state"], obs["state"], atol=1e-6, rtol=0)
    # poses: kinematics of the same qpos (float32 FK vs simulator), tight
    torch.testing.assert_close(ref["privileged_state"][:, :LIN0], obs["privileged_state"][:, :LIN0], atol=1e-6,
                               rtol=0)
    # velocities: finite differences of the clip vs the simulator's velocities at finite-difference qvel
    lin_err = (ref["privileged_state"][:, LIN0:ANG0] - obs["privileged_state"][:, LIN0:ANG0]).abs().max()
    ang_err = (ref["privileged_state"][:, ANG0:] - obs["privileged_state"][:, ANG0:]).abs().max()
    assert lin_err < 0.015, lin_err  # measured 0.003 m/s on these frames (body speeds up to 0.47 m/s)
    assert ang_err < 0.01, ang_err  # measured 0.0007 rad/s


def test_partial_reset_leaves_other_worlds_history_alone(robot, sim):
    env = HumanoidEnv(robot, config(3), sim=sim)
    env.reset()
    for k in range(3):
        env.step(torch.full((3, N_JOINTS), 0.1 * (k + 1)))
    before = {key: buf.clone() for key, buf in env.history.items()}
    env.reset(torch.tensor([1]))
    for key, buf in env.history.items():
        torch.testing.assert_close(buf[[0, 2]], before[key][[0, 2]], atol=0, rtol=0)  # untouched
        assert torch.count_nonzero(buf[1, 1:]) == 0  # the reset world holds only its new state
