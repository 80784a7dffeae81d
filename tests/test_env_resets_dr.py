"""HumanoidEnv resets, episode ends, domain randomisation, determinism and the PD stand on G1 (CPU backend).

Truth: the motion clip's own frames and the raw LAFAN1 CSV rows, the spec's numbers (standing height 0.785 m,
default pose, PD gains), the compiled MjModel's fields, and hand-computed PD torques.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from ufo_robots.g1 import g1_spec

from ufo_core.env.config import DomainRandomization, EnvConfig, ObservationNoise
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.cache import MotionCache
from ufo_core.motion.library import MotionLibrary
from ufo_core.motion.manifest import DatasetEntry, Manifest
from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import build_sim_model

MOTIONS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
LAFAN = MOTIONS / "lafan1_g1"
STANDING_HEIGHT = 0.785
DT = 0.02
N_JOINTS = 29


# ---------------------------------------------------------------------------------------------- helpers


def config(n: int, *, dr: DomainRandomization | None = None, noise: bool = False, **kw) -> EnvConfig:
    return EnvConfig(num_envs=n, backend="mujoco", threads=2, noise=ObservationNoise(enabled=noise),
                     domain_rand=dr if dr is not None else DomainRandomization.off(), **kw)


def only(**terms) -> DomainRandomization:
    return DomainRandomization.off().model_copy(update=terms)


def quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return out


def quat_mat(q) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def f32(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32)


def zeros(n: int) -> torch.Tensor:
    return torch.zeros(n, N_JOINTS)


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def synthetic(robot):
    return MotionLibrary.synthetic(robot)


@pytest.fixture(scope="module")
def lafan_short(robot, tmp_path_factory):
    """60 rows (2 s at 30 fps) of one LAFAN1 G1 clip, imported at 50 Hz: a library with one short clip."""
    files = sorted(LAFAN.glob("*.csv")) if LAFAN.is_dir() else []
    if not files:
        pytest.skip(f"no LAFAN1 G1 data under {LAFAN}")
    source = LAFAN / "walk1_subject1.csv" if (LAFAN / "walk1_subject1.csv").is_file() else files[0]
    base = tmp_path_factory.mktemp("lafan")
    lines = source.read_text().splitlines(keepends=True)[100:160]
    (base / "short.csv").write_text("".join(lines))
    raw = np.loadtxt(base / "short.csv", delimiter=",")
    library = MotionLibrary.from_manifest(
        Manifest(robot="g1", datasets=[DatasetEntry(name="lafan", paths=["short.csv"], fps=30.0)]), base, robot,
        cache=MotionCache(base / "cache"))
    return library, raw


# ---------------------------------------------------------------------------------------------- resets


def test_lafan_reset_reproduces_a_clip_frame_exactly(robot, sim, lafan_short):
    library, raw = lafan_short
    assert len(library.clips) == 1
    clip = library.clips[0].clip
    assert clip.num_frames == 99  # 59 source intervals of 1/30 s at 50 Hz
    env = HumanoidEnv(robot, config(48, lie_down_prob=0.0), library, sim=sim)
    env.reset()
    state = env.backend.state()
    joints = state.qpos[:, env.qpos_addr]
    frames = (joints[:, None].double() - torch.as_tensor(clip.joint_pos)[None]).abs().amax(-1).argmin(-1).numpy()
    assert len(set(frames.tolist())) > 10
    torch.testing.assert_close(joints, f32(clip.joint_pos[frames]), atol=0, rtol=0)
    torch.testing.assert_close(state.qpos[:, :3], f32(clip.root_pos[frames]), atol=0, rtol=0)
    torch.testing.assert_close(state.qpos[:, 3:7], f32(clip.root_quat[frames]), atol=0, rtol=0)
    # velocities: the import's (differentiated at 30 fps, root ones smoothed; test_motion_velocity.py checks
    # them against analytic motion); the free joint's angular velocity is in the root frame
    vel = library.clips[0].data.velocities
    torch.testing.assert_close(state.qvel[:, :3], f32(vel.root_lin[frames]), atol=1e-6, rtol=0)
    torch.testing.assert_close(state.qvel[:, env.dof_addr], f32(vel.joint[frames]), atol=1e-5, rtol=0)
    omega = vel.root_ang[frames]
    local = np.stack([quat_mat(clip.root_quat[f]).T @ w for f, w in zip(frames, omega, strict=True)])
    torch.testing.assert_close(state.qvel[:, 3:6], f32(local), atol=1e-5, rtol=0)
    # 50 Hz frame 5i is at t = i/10 s, exactly on 30 Hz source row 3i: compare with the raw CSV row
    on_grid = [(w, f) for w, f in enumerate(frames) if f % 5 == 0]
    assert on_grid
    for w, f in on_grid:
        row = raw[3 * f // 5]
        np.testing.assert_allclose(state.qpos[w, :3].double().numpy(), row[:3], atol=1e-6)
        xyzw = row[3:7] / np.linalg.norm(row[3:7])
        wxyz = np.array([xyzw[3], *xyzw[:3]])
        q = state.qpos[w, 3:7].double().numpy()
        np.testing.assert_allclose(q * np.sign(q @ wxyz), wxyz, atol=1e-6)
        np.testing.assert_allclose(joints[w].double().numpy(), row[7:], atol=1e-6)


def test_lying_down_start(robot, sim, synthetic):
    """The reference's fall states: root at 0.64 of the standing height, turned ±90° about the world x axis with
    one sign per reset call; joints and the root's world-frame velocities are the frame's."""
    env = HumanoidEnv(robot, config(16, lie_down_prob=1.0, seed=1), synthetic, sim=sim)
    m = env.motions
    call_signs = []
    for call in range(8):
        env.reset() if call % 2 == 0 else env.reset(torch.arange(3, 13))
        worlds = range(16) if call % 2 == 0 else range(3, 13)
        state = env.backend.state()
        # joint positions are the frame's: find the frame
        dist = (state.qpos[:, None, env.qpos_addr] - m.joint_pos[None]).abs().amax(-1)
        flat = dist.argmin(-1)
        assert torch.all(dist.min(-1).values == 0)
        torch.testing.assert_close(state.qpos[:, 2], torch.full((16,), 0.64 * STANDING_HEIGHT), atol=0, rtol=0)
        # (atol: frames of a still clip share their joint positions, so the frame found may be a neighbour)
        torch.testing.assert_close(state.qvel[:, env.dof_addr], m.joint_vel[flat], atol=1e-6, rtol=0)
        # the root keeps the frame's linear velocity (world frame) and its world-frame angular velocity: the free
        # joint holds it in the turned root's frame, so MuJoCo's rotation of it by the new quaternion gives it back
        torch.testing.assert_close(state.qvel[:, :3], m.root_lin_vel[flat], atol=1e-6, rtol=0)
        signs = []
        for w in worlds:
            q_env = state.qpos[w, 3:7].double().numpy()
            q_frame = m.root_quat[flat[w]].double().numpy()
            world_omega = np.zeros(3)
            mujoco.mju_rotVecQuat(world_omega, state.qvel[w, 3:6].double().numpy(), q_env)
            np.testing.assert_allclose(world_omega, m.root_ang_vel[flat[w]].double().numpy(), atol=1e-5)
            rel = quat_mul(q_env, q_frame * [1, -1, -1, -1])  # q_env q_frame^-1: the tilt applied in the world
            rel *= np.sign(rel[0])
            np.testing.assert_allclose(np.abs(rel), [np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0], atol=1e-6)
            signs.append(np.sign(rel[1]))  # ±90° about world x
            up = quat_mat(q_env)[:, 2]
            frame_up = quat_mat(q_frame)[:, 2]
            assert abs(up[2]) < 0.1, up  # the up axis lies (nearly) horizontal; the frames are (nearly) upright
            np.testing.assert_allclose(up, [frame_up[0], -signs[-1] * frame_up[2], signs[-1] * frame_up[1]],
                                       atol=1e-6)
        assert len(set(signs)) == 1, signs  # one sign for every lying world of a reset call
        call_signs.append(signs[0])
    assert set(call_signs) == {-1.0, 1.0}  # drawn anew at each call
    moving = m.root_lin_vel[flat].norm(dim=-1) > 0.01
    assert moving.any()  # some of the frames move: the velocities kept are not all zero


def test_default_pose_reset_without_library(robot, sim):
    env = HumanoidEnv(robot, config(3), sim=sim)
    env.reset()
    for _ in range(5):
        env.step(torch.full((3, N_JOINTS), 0.2))
    moved = env.backend.state().qpos.clone()
    obs = env.reset(torch.tensor([0, 2]))
    state = env.backend.state()
    expected = np.zeros(36)
    expected[2], expected[3] = STANDING_HEIGHT, 1.0
    defaults = {"hip_pitch": -0.1, "knee": 0.3, "ankle_pitch": -0.2}
    for i, name in enumerate(robot.spec.joint_names):
        expected[7 + i] = next((v for k, v in defaults.items() if name.endswith(f"{k}_joint")), 0.0)
    assert robot.control_order_matches_model
    for w in (0, 2):
        torch.testing.assert_close(state.qpos[w], f32(expected), atol=0, rtol=0)
        assert torch.count_nonzero(state.qvel[w]) == 0
        s = obs["state"][w]
        assert torch.count_nonzero(s[:58]) == 0 and torch.count_nonzero(s[61:]) == 0
        torch.testing.assert_close(s[58:61], torch.tensor([0.0, 0.0, -1.0]), atol=0, rtol=0)
        assert torch.count_nonzero(obs["last_action"][w]) == 0
        assert torch.count_nonzero(obs["history_actor"][w]) == 0
    torch.testing.assert_close(state.qpos[1], moved[1], atol=0, rtol=0)  # world 1 was not reset


# ---------------------------------------------------------------------------------------------- episode ends


def test_max_episode_steps():
    assert EnvConfig().max_episode_steps == 500
    assert EnvConfig(episode_s=0.1).max_episode_steps == 5


def test_time_out_truncation_returns_final_observation_and_resets(robot, sim):
    env = HumanoidEnv(robot, config(2, episode_s=0.1), sim=sim)
    twin = HumanoidEnv(robot, config(2, episode_s=10.0), sim=sim)  # same worlds, no time-out
    fresh = env.reset()
    twin.reset()
    for k in range(1, 7):
        result, other = env.step(zeros(2)), twin.step(zeros(2))
        assert not result.terminated.any()
        if k != 5:
            assert not result.truncated.any() and result.final_observation is None, k
            continue
        assert result.truncated.all()
        final = result.final_observation
        assert final is not None and set(final) == set(fresh)
        for key in fresh:  # the observation before the reset is the one the twin sees at step 5 ...
            torch.testing.assert_close(final[key], other.obs[key], atol=0, rtol=0)
            # ... and the returned one is a fresh start
            torch.testing.assert_close(result.obs[key], fresh[key], atol=0, rtol=0, msg=key)
        assert not torch.equal(final["privileged_state"], fresh["privileged_state"])
        torch.testing.assert_close(env.backend.state().qpos, f32(np.stack([robot.default_qpos()] * 2)), atol=0,
                                   rtol=0)


def test_fall_termination(robot, sim, synthetic):
    threshold = 0.5 * STANDING_HEIGHT
    env = HumanoidEnv(robot, config(2, lie_down_prob=1.0, fall_height_fraction=0.5), synthetic, sim=sim)
    timeout_only = HumanoidEnv(robot, config(2, lie_down_prob=1.0), synthetic, sim=sim)
    prev = env.reset()["privileged_state"][:, 0]
    timeout_only.reset()
    ended = torch.zeros(2, dtype=torch.bool)
    for _ in range(60):
        result = env.step(zeros(2))
        assert not timeout_only.step(zeros(2)).terminated.any()
        assert not result.truncated.any()
        if result.terminated.any():
            ids = torch.nonzero(result.terminated).flatten()
            height = result.final_observation["privileged_state"][:, 0]
            assert torch.all(height < threshold) and torch.all(prev[ids] >= threshold)
            # the world restarts lying down at 0.64 of the standing height
            torch.testing.assert_close(result.obs["privileged_state"][ids, 0],
                                       torch.full((ids.numel(),), 0.64 * STANDING_HEIGHT), atol=0, rtol=0)
            ended[ids] = True
        else:
            assert result.final_observation is None
            assert torch.all(result.obs["privileged_state"][:, 0] >= threshold)
        prev = result.obs["privileged_state"][:, 0]
    assert ended.all()


# ---------------------------------------------------------------------------------------------- DR


def fields(env: HumanoidEnv) -> dict[str, np.ndarray]:
    return {f: env.backend.model_field(f).double().numpy() for f in ("body_mass", "body_ipos", "geom_friction")}


def model_fields(sim) -> dict[str, np.ndarray]:
    return {f: getattr(sim.model, f).copy() for f in ("body_mass", "body_ipos", "geom_friction")}


def test_domain_randomization_off_leaves_the_model_alone(robot, sim):
    env = HumanoidEnv(robot, config(3), sim=sim)
    obs = env.reset()
    for name, value in fields(env).items():
        np.testing.assert_array_equal(value, np.broadcast_to(model_fields(sim)[name], value.shape), err_msg=name)
    assert torch.count_nonzero(obs["state"][:, :29]) == 0  # no default-pose offset


def test_com_offset_moves_only_the_torso_com(robot, sim):
    env = HumanoidEnv(robot, config(4, dr=only(com_offset=True)), sim=sim)
    got, ref = fields(env), model_fields(sim)
    torso = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    shift = got["body_ipos"] - ref["body_ipos"][None]
    assert np.all(np.abs(shift[:, torso]) <= 0.02 + 1e-7) and np.all(np.abs(shift[:, torso]) > 0)
    assert not np.allclose(shift[0, torso], shift[1, torso])  # drawn per world
    np.testing.assert_allclose(np.delete(shift, torso, axis=1), 0.0, atol=1e-7)
    np.testing.assert_allclose(got["body_mass"], np.broadcast_to(ref["body_mass"], got["body_mass"].shape),
                               rtol=1e-7)
    np.testing.assert_allclose(got["geom_friction"], np.broadcast_to(ref["geom_friction"], (4, sim.model.ngeom, 3)),
                               rtol=1e-7)


def test_link_mass_scales_masses_only(robot, sim):
    env = HumanoidEnv(robot, config(4, dr=only(link_mass=True)), sim=sim)
    got, ref = fields(env), model_fields(sim)
    assert np.all(got["body_mass"][:, 0] == 0)
    ratio = got["body_mass"][:, 1:] / ref["body_mass"][None, 1:]
    assert np.all(ratio >= 0.95 - 1e-6) and np.all(ratio <= 1.05 + 1e-6)
    assert np.std(ratio) > 0.01
    np.testing.assert_allclose(got["body_ipos"], np.broadcast_to(ref["body_ipos"], got["body_ipos"].shape),
                               atol=1e-7)
    np.testing.assert_allclose(got["geom_friction"], np.broadcast_to(ref["geom_friction"], (4, sim.model.ngeom, 3)),
                               rtol=1e-7)


def test_friction_randomizes_robot_geoms_and_not_the_floor(robot, sim):
    env = HumanoidEnv(robot, config(4, dr=only(friction=True)), sim=sim)
    got, ref = fields(env), model_fields(sim)
    fr = got["geom_friction"]
    floor = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    robot_geoms = sim.model.geom_bodyid > 0
    assert floor >= 0 and not robot_geoms[floor] and robot_geoms.sum() == sim.model.ngeom - 1
    slide = fr[:, robot_geoms, 0]
    assert np.all(slide >= 0.5 - 1e-6) and np.all(slide <= 1.25 + 1e-6) and np.std(slide) > 0.1
    np.testing.assert_allclose(fr[:, floor], np.broadcast_to(ref["geom_friction"][floor], (4, 3)), rtol=1e-7)
    np.testing.assert_allclose(fr[:, :, 1:], np.broadcast_to(ref["geom_friction"][:, 1:], (4, sim.model.ngeom, 2)),
                               rtol=1e-7)  # torsional and rolling friction untouched
    np.testing.assert_allclose(got["body_mass"], np.broadcast_to(ref["body_mass"], got["body_mass"].shape),
                               rtol=1e-7)


def test_domain_randomization_keeps_untouched_entries_bit_exact(robot, sim):
    env = HumanoidEnv(robot, config(2, dr=only(friction=True, com_offset=True)), sim=sim)
    batch = env.backend._batch
    floor = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    torso = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    friction, ipos = batch.get_model(0).geom_friction, batch.get_model(0).body_ipos
    np.testing.assert_array_equal(friction[floor], sim.model.geom_friction[floor])
    np.testing.assert_array_equal(friction[:, 1:], sim.model.geom_friction[:, 1:])
    np.testing.assert_array_equal(np.delete(ipos, torso, 0), np.delete(sim.model.body_ipos, torso, 0))


def test_default_pose_offset_shifts_pd_target_and_observed_zero(robot, sim):
    # control at the physics rate: the one substep's actuator force is the PD law at the reset state itself
    env = HumanoidEnv(robot, config(4, dr=only(default_pose_offset=True), control_hz=200.0), sim=sim)
    obs = env.reset()
    delta = -obs["state"][:, :29].double()  # q = default at a default reset, so state[:29] = -δ
    assert torch.all(delta.abs() <= 0.02) and torch.all(delta != 0)
    torch.testing.assert_close(env.backend.state().qpos[:, env.qpos_addr], env.default_pos.expand(4, -1), atol=0,
                               rtol=0)
    result = env.step(zeros(4))
    kp = torch.as_tensor(robot.spec.kp)
    torque = env.backend.state().actuator_force.double()
    torch.testing.assert_close(torque, kp * delta, atol=2e-5, rtol=1e-5)  # τ = Kp (q_default + δ - q) - Kd·0
    torch.testing.assert_close(result.aux["torques"].double(), ((kp * delta) ** 2).sum(-1), rtol=1e-4, atol=1e-6)
    again = -env.reset()["state"][:, :29].double()
    assert not torch.allclose(again, delta)  # redrawn at every reset


def test_push_changes_only_the_root_velocity(robot, sim):
    pushed = HumanoidEnv(robot, config(3, dr=only(push=True, push_interval_s=[DT, DT]), seed=4), sim=sim)
    plain = HumanoidEnv(robot, config(3, seed=4), sim=sim)
    a, b = pushed.reset(), plain.reset()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=0, rtol=0)
    for _ in range(2):  # a push at every control step
        pushed.step(zeros(3))
        plain.step(zeros(3))
        sa, sb = pushed.backend.state(), plain.backend.state()
        torch.testing.assert_close(sa.qpos, sb.qpos, atol=0, rtol=0)
        torch.testing.assert_close(sa.body_pos, sb.body_pos, atol=0, rtol=0)
        dv = (sa.qvel - sb.qvel).double()
        assert torch.all(dv[:, [0, 1, 3, 4, 5]].abs() <= 0.5 + 1e-6)
        assert torch.all(dv[:, [0, 1, 3, 4, 5]] != 0)
        assert torch.count_nonzero(dv[:, 2]) == 0 and torch.count_nonzero(dv[:, 6:]) == 0
        exact = (torch.from_numpy(np.array(pushed.backend._qpos)), torch.from_numpy(np.array(pushed.backend._qvel)))
        plain.backend.set_state(torch.arange(3), *exact)  # continue both from the pushed state, in doubles


def test_push_keeps_positions_bit_exact(robot, sim):
    pushed = HumanoidEnv(robot, config(2, dr=only(push=True, push_interval_s=[DT, DT])), sim=sim)
    plain = HumanoidEnv(robot, config(2), sim=sim)
    pushed.reset()
    plain.reset()
    pushed.step(zeros(2))
    plain.step(zeros(2))
    q_pushed, q_plain = np.array(pushed.backend._qpos), np.array(plain.backend._qpos)  # the simulator's doubles
    np.testing.assert_array_equal(q_pushed, q_plain)
    np.testing.assert_array_equal(np.array(pushed.backend._qvel)[:, 6:], np.array(plain.backend._qvel)[:, 6:])


# ---------------------------------------------------------------------------------------------- determinism


def test_seeded_rollout_is_reproducible_and_seed_dependent(robot, sim, synthetic):
    def rollout(seed: int) -> list[dict[str, torch.Tensor]]:
        env = HumanoidEnv(robot, config(4, dr=DomainRandomization(), noise=True, seed=seed), synthetic, sim=sim)
        gen = torch.Generator().manual_seed(123)
        out = [env.reset()]
        for _ in range(20):
            result = env.step(0.3 * (2 * torch.rand(4, N_JOINTS, generator=gen) - 1))
            out.append({**result.obs, **{f"aux_{k}": v for k, v in result.aux.items()}})
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    for x, y in zip(a, b, strict=True):
        for key in x:
            torch.testing.assert_close(x[key], y[key], atol=0, rtol=0, msg=key)
    assert not torch.equal(a[0]["state"], c[0]["state"])
    assert not torch.equal(a[-1]["privileged_state"], c[-1]["privileged_state"])


# ---------------------------------------------------------------------------------------------- PD stand


def test_zero_action_stays_up_for_half_a_second(robot, sim):
    # Zero action does not stand for long with the spec's gains (the armature rule at 10 Hz, the reference's):
    # the arms sag under gravity (shoulder pitch 14 N·m/rad: about 0.15 rad), the centre of mass moves past the
    # toes and the ankles (2 x 28.5 N·m/rad, far below m·g·h ≈ 230) cannot pull it back. The root drops below
    # 0.6 m after about 1 s. The first 0.5 s must hold.
    env = HumanoidEnv(robot, config(1), sim=sim)
    env.reset()
    for _ in range(25):
        env.step(zeros(1))
        assert env.backend.state().qpos[0, 2] > 0.6


def test_zero_action_stands_for_two_seconds_with_stiffer_pd():
    # The same PD law, environment and contacts hold the default pose for 2 s once the gains are high enough:
    # at 55 Hz (Kp 30x the spec's) the robot stands still, at 10x it still falls. So the fall above is the
    # reference's gains, not the PD path; this test fails if actuators, targets or signs are wrong.
    spec = g1_spec()
    stiff = RobotModel.load(spec.model_copy(update={"pd": spec.pd.model_copy(update={"natural_freq_hz": 55.0})}))
    worst, lowest = hold_error(stiff, build_sim_model(stiff))
    assert lowest > 0.75
    assert worst < 0.05


def without_gravity(sim, *, contacts: bool):
    model = copy.deepcopy(sim.model)
    model.opt.gravity[:] = 0.0
    if not contacts:
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return dataclasses.replace(sim, model=model)


def hold_error(robot, sim) -> tuple[float, float]:
    """Over 2 s of zero action from the default pose: (largest joint error from it, lowest root height)."""
    env = HumanoidEnv(robot, config(1), sim=sim)
    env.reset()
    worst, lowest = 0.0, float("inf")
    for _ in range(100):  # 2 s
        env.step(zeros(1))
        qpos = env.backend.state().qpos[0]
        worst = max(worst, float((qpos[env.qpos_addr] - env.default_pos).abs().max()))
        lowest = min(lowest, float(qpos[2]))
    return worst, lowest


def test_pd_holds_default_pose_without_gravity_or_contacts(robot, sim):
    assert hold_error(robot, without_gravity(sim, contacts=False))[0] < 1e-3


def test_pd_holds_default_pose_without_gravity(robot, sim):
    assert hold_error(robot, without_gravity(sim, contacts=True))[0] < 1e-3
