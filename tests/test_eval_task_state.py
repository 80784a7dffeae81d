"""TaskState on G1 (CPU backend): a live environment put into motion frames and the same frames read from the
motion library give the same state, and the derived quantities mean what they say.

Truth: the motion frames themselves (the library's FK and finite differences), MuJoCo's own centre of mass
and subtree velocity (mj_subtreeVel) computed independently with MjData, and hand-made rotations.
Data: two short excerpts of real LAFAN1 G1 clips (a walk and a run) when ../shared is present, else the
synthetic clips the project generates for any robot.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from tests.test_env_observations import unsmoothed
from ufo_core.env import quat
from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.eval.rewards import REWARDS, evaluate_reward
from ufo_core.eval.task_state import ROLES, TaskState
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest

MOTIONS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
LAFAN = MOTIONS / "lafan1_g1"
EXCERPTS = ("walk1_subject1", "run1_subject2")  # 60 rows (2 s at 30 fps) of each, from row 100 on
N = 16


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def library(robot, tmp_path_factory) -> MotionLibrary:
    if not all((LAFAN / f"{name}.csv").is_file() for name in EXCERPTS):
        return MotionLibrary.synthetic(robot)
    base = tmp_path_factory.mktemp("lafan")  # LAFAN1 is read at run time, never copied into the repo
    for name in EXCERPTS:
        (base / f"{name}.csv").write_text("".join((LAFAN / f"{name}.csv").read_text().splitlines(True)[100:160]))
    manifest = Manifest(robot="g1", datasets=[DatasetEntry(name="lafan", paths=[f"{n}.csv" for n in EXCERPTS],
                                                           fps=30.0)])
    return MotionLibrary.from_manifest(manifest, base, robot)


@pytest.fixture(scope="module")
def env(robot, sim, library) -> HumanoidEnv:
    cfg = EnvConfig(num_envs=N, backend="mujoco", threads=1, noise=ObservationNoise(enabled=False),
                    domain_rand=DomainRandomization.off(), lie_down_prob=0.0)
    env = HumanoidEnv(robot, cfg, library, sim=sim)
    # plain central differences in place of the library's smoothed root and body velocities, which the
    # simulator's J(q)·q̇ of unsmoothed joint velocities would not reproduce (see `unsmoothed`)
    env.motions = unsmoothed(env.motions, env.dt)
    return env


@pytest.fixture(scope="module")
def frames(env) -> torch.Tensor:
    """N flat frame indices spread over every clip; the worlds are put into exactly these frames, the way the
    environment's reset does (the free joint's angular velocity in the root frame)."""
    m = env.motions
    f = torch.linspace(0, m.root_pos.shape[0] - 1, N).round().long()
    qpos = env.default_qpos.expand(N, -1).clone()
    qvel = torch.zeros(N, env.sim.model.nv)
    qpos[:, :3], qpos[:, 3:7], qpos[:, env.qpos_addr] = m.root_pos[f], m.root_quat[f], m.joint_pos[f]
    qvel[:, :3], qvel[:, env.dof_addr] = m.root_lin_vel[f], m.joint_vel[f]
    qvel[:, 3:6] = quat.rotate_inverse(m.root_quat[f], m.root_ang_vel[f])
    env.backend.set_state(torch.arange(N), qpos, qvel)
    return f


def same_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|⟨a, b⟩| of unit quaternions: 1 for the same rotation (q and −q are one rotation)."""
    return (a * b).sum(-1).abs()


def test_from_env_agrees_with_from_motion(env, frames):
    live, expert = TaskState.from_env(env), TaskState.from_motion(env, frames)
    assert live.num_states == expert.num_states == N
    # What the worlds were set to comes back exactly (up to float32 and the root-frame round trip of ω).
    for name in ("root_pos", "root_quat", "joint_pos", "root_lin_vel", "joint_vel"):
        torch.testing.assert_close(getattr(live, name), getattr(expert, name), atol=1e-6, rtol=0)
    torch.testing.assert_close(live.root_ang_vel, expert.root_ang_vel, atol=1e-5, rtol=0)
    # Positions are forward kinematics of the same pose on both sides (MuJoCo in float64, stored in float32),
    # the virtual head included.
    for role in ROLES:
        torch.testing.assert_close(live.bodies[role], expert.bodies[role], atol=1e-5, rtol=0)
        assert torch.all(same_rotation(live.body_quat[role], expert.body_quat[role]) > 1 - 1e-5), role
    torch.testing.assert_close(live.com_pos, expert.com_pos, atol=1e-5, rtol=0)
    torch.testing.assert_close(live.torso_up, expert.torso_up, atol=1e-5, rtol=0)
    torch.testing.assert_close(live.heading, expert.heading, atol=1e-5, rtol=0)
    # Body velocities: the library's are central differences of FK positions, the simulator's are J(q)·q̇ with
    # q̇ itself a central difference of q. They agree to second order in the 20 ms step (FK curvature · Δq²/dt
    # and jerk · dt²/6): measured ≤ 1.3 cm/s on these frames (hands at up to 2.2 m/s in the run), so
    # 3 cm/s + 3 % leaves room, while a frame error (body-frame ω taken as world-frame, a wrong body) is far larger.
    for role in ROLES:
        torch.testing.assert_close(live.body_lin_vel[role], expert.body_lin_vel[role], atol=0.03, rtol=0.03)
    torch.testing.assert_close(live.com_lin_vel, expert.com_lin_vel, atol=0.03, rtol=0.03)
    assert expert.body_lin_vel["left_hand"].norm(dim=-1).max() > 0.2  # the frames do move


def test_root_velocities_are_world_frame(robot, sim):
    """A tilted, spinning root: the free joint's body-frame angular velocity comes out world-frame, equal to the
    simulator's own root angular velocity and to MuJoCo's rotation of it by the root quaternion."""
    cfg = EnvConfig(num_envs=2, backend="mujoco", threads=1, domain_rand=DomainRandomization.off())
    spinning = HumanoidEnv(robot, cfg, sim=sim)
    tilt = torch.tensor([[math.cos(0.3), math.sin(0.3), 0.0, 0.0], [math.cos(0.6), 0.0, math.sin(0.6), 0.0]])
    qpos = spinning.default_qpos.expand(2, -1).clone()
    qpos[:, 3:7] = quat.multiply(quat.about_z(torch.tensor([0.4, -1.0])), tilt)
    qvel = torch.zeros(2, sim.model.nv)
    qvel[:, :6] = torch.tensor([[0.3, -0.2, 0.1, 1.0, -2.0, 0.5], [0.0, 0.4, 0.0, -0.7, 0.2, 3.0]])
    spinning.backend.set_state(torch.arange(2), qpos, qvel)
    live, sim_state = TaskState.from_env(spinning), spinning.backend.state()
    expected = np.zeros((2, 3))
    for w in range(2):
        mujoco.mju_rotVecQuat(expected[w], qvel[w, 3:6].double().numpy(), qpos[w, 3:7].double().numpy())
    torch.testing.assert_close(live.root_ang_vel, torch.as_tensor(expected, dtype=torch.float32), atol=1e-5, rtol=0)
    torch.testing.assert_close(live.root_ang_vel, sim_state.body_ang_vel[:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(live.root_lin_vel, sim_state.body_lin_vel[:, 0], atol=1e-5, rtol=0)
    assert not torch.allclose(live.root_ang_vel, qvel[:, 3:6], atol=0.1)  # the two frames differ here


def test_centre_of_mass_matches_mujoco(env, frames):
    live, sim_state = TaskState.from_env(env), env.backend.state()
    m = env.sim.model
    data = mujoco.MjData(m)
    for w in (0, N // 2, N - 1):
        data.qpos[:] = sim_state.qpos[w].double().numpy()
        data.qvel[:] = sim_state.qvel[w].double().numpy()
        mujoco.mj_forward(m, data)
        mujoco.mj_subtreeVel(m, data)
        np.testing.assert_allclose(live.com_pos[w].numpy(), data.subtree_com[1], atol=1e-5)
        np.testing.assert_allclose(live.com_lin_vel[w].numpy(), data.subtree_linvel[1], atol=1e-4)


def test_rewards_on_expert_frames(env, frames):
    state = TaskState.from_motion(env, frames)
    for name, fn in REWARDS.items():
        value = evaluate_reward(fn, state, name=name)
        assert torch.all((value >= 0) & (value <= 1)), name


def test_from_motion_needs_a_library(robot, sim):
    cfg = EnvConfig(num_envs=2, backend="mujoco", threads=1, domain_rand=DomainRandomization.off())
    with pytest.raises(ValueError, match="no motion library"):
        TaskState.from_motion(HumanoidEnv(robot, cfg, sim=sim), torch.tensor([0]))


# ---------------------------------------------------------------------------------------------- derived terms


def hand_made(root_quat: torch.Tensor, torso_quat: torch.Tensor | None = None, **fields) -> TaskState:
    n = root_quat.shape[0]
    v3 = torch.zeros(n, 3)
    torso_quat = root_quat if torso_quat is None else torso_quat
    base = {"root_pos": v3, "root_quat": root_quat, "root_lin_vel": v3, "root_ang_vel": v3,
            "joint_pos": torch.zeros(n, 2), "joint_vel": torch.zeros(n, 2),
            "bodies": dict.fromkeys(ROLES, v3), "body_quat": {r: torso_quat for r in ROLES},
            "body_lin_vel": dict.fromkeys(ROLES, v3), "com_pos": v3, "com_lin_vel": v3, "standing_height": 0.5,
            "default_joint_pos": torch.zeros(2)}
    return TaskState(**(base | fields))


def test_heading_frame_and_torso_axes():
    yaw = torch.tensor([0.0, math.pi / 2, -2.0])
    pitch = quat.multiply(quat.about_z(yaw), torch.tensor([math.cos(math.pi / 8), 0.0, math.sin(math.pi / 8), 0.0]))
    state = hand_made(pitch)  # yawed, then pitched forward by 45° about the body's y axis
    torch.testing.assert_close(state.heading, yaw)
    forward_world = torch.stack([torch.cos(yaw), torch.sin(yaw), torch.zeros(3)], dim=-1)
    torch.testing.assert_close(state.to_heading_frame(forward_world), torch.tensor([[1.0, 0, 0]] * 3), atol=1e-6,
                               rtol=0)
    s = math.sqrt(0.5)
    torch.testing.assert_close(state.torso_forward, torch.cat([s * forward_world[:, :2], torch.full((3, 1), -s)], 1),
                               atol=1e-6, rtol=0)
    torch.testing.assert_close(state.torso_up, torch.cat([s * forward_world[:, :2], torch.full((3, 1), s)], 1),
                               atol=1e-6, rtol=0)


def test_validation_names_the_field():
    q = torch.tensor([[1.0, 0, 0, 0]])
    with pytest.raises(ValueError, match="root_lin_vel has shape"):
        hand_made(q, root_lin_vel=torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"bodies lacks the roles \['head'\]"):
        hand_made(q, bodies={r: torch.zeros(1, 3) for r in ROLES if r != "head"})
    with pytest.raises(ValueError, match="joint_pos"):
        hand_made(q, joint_pos=torch.zeros(1, 3))
    with pytest.raises(ValueError, match="standing_height"):
        hand_made(q, standing_height=0.0)
