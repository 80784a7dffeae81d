"""Unitree H1 and Booster T1 specs against their Menagerie models: the spec agrees with the MJCF, the default
pose stands flat on the ground, the gains are the documented ones, and the training model, the synthetic
motions, the real H1 LAFAN1 CSVs and a short environment rollout all work for both robots."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from ufo_robots.h1 import h1_spec
from ufo_robots.t1 import t1_spec

from ufo_core.env.config import EnvConfig
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.motion.kinematics import forward_kinematics
from ufo_core.motion.library import import_file
from ufo_core.motion.synth import DEFAULT_MOTION_NAMES, synthesize_default_motions
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import build_sim_model

CM = 0.01
MM = 0.001
LAFAN1_H1 = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "motions" / "lafan1_h1"
SPECS = {"h1": h1_spec, "booster-t1": t1_spec}


@pytest.fixture(scope="module", params=list(SPECS))
def robot(request) -> RobotModel:
    return RobotModel.load(SPECS[request.param]())


@pytest.fixture(scope="module")
def h1() -> RobotModel:
    return RobotModel.load(h1_spec())


@pytest.fixture(scope="module")
def t1() -> RobotModel:
    return RobotModel.load(t1_spec())


def by_joint(robot: RobotModel, values: np.ndarray) -> dict[str, float]:
    return dict(zip(robot.spec.joint_names, values.tolist(), strict=True))


def default_pose_data(robot: RobotModel) -> mujoco.MjData:
    data = mujoco.MjData(robot.model)
    data.qpos[:] = robot.default_qpos()
    mujoco.mj_kinematics(robot.model, data)
    return data


def geom_lowest_z(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> float:
    """Lowest world z of a capsule or box (the only foot colliders of these two models)."""
    up, size, z = data.geom_xmat[geom].reshape(3, 3)[2], model.geom_size[geom], data.geom_xpos[geom, 2]
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return float(z - size[0] - size[1] * abs(up[2]))
    assert model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX
    return float(z - np.abs(up) @ size)


# ---------------------------------------------------------------------------------------------- the spec
def test_spec_matches_the_mjcf(robot):
    """Joints are the actuated joints in actuator order; armature and torque limits are the MJCF's."""
    m, spec = robot.model, robot.spec
    actuated = [m.joint(int(m.actuator_trnid[a, 0])).name for a in range(m.nu)]
    assert spec.joint_names == actuated and spec.num_joints == {"h1": 19, "booster-t1": 23}[spec.name]
    assert robot.control_order_matches_model
    np.testing.assert_array_equal([j.armature for j in spec.joints], m.dof_armature[robot.dof_addr])
    # H1 has motor actuators, whose ctrlrange is the torque; T1's position actuators are limited by the
    # joints' actuatorfrcrange.
    limits = m.actuator_ctrlrange[:, 1] if spec.name == "h1" else m.jnt_actfrcrange[robot.joint_ids, 1]
    np.testing.assert_array_equal(spec.effort_limit, limits)


def test_h1_extended_bodies_sit_at_the_head_and_hand_spheres(h1):
    """The virtual head and hands are the centres of the MJCF's head and hand collision spheres."""
    m = h1.model
    spheres = {m.body(m.geom_bodyid[g]).name: m.geom_pos[g] for g in range(m.ngeom)
               if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_contype[g]}
    for ext in h1.spec.extended_bodies:
        np.testing.assert_allclose(ext.offset, spheres[ext.parent], err_msg=ext.name)
    assert len(h1.body_names) == 23 and h1.body_names[-3:] == ["head_link", "left_hand_link", "right_hand_link"]
    assert h1.spec.ankle_roll_joints == []


def test_t1_default_pose_is_the_home_keyframe(t1):
    m = t1.model
    home = m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")]
    np.testing.assert_allclose(t1.spec.default_pos, home[t1.qpos_addr])
    assert abs(t1.spec.standing_height - home[2]) < 2 * MM  # the keyframe root sinks the feet by 0.85 mm
    assert t1.spec.ankle_roll_joints == ["Left_Ankle_Roll", "Right_Ankle_Roll"]


def test_default_pose_stands_with_flat_feet(robot):
    """Each foot's lowest collision point is within 2 mm of z = 0 at the standing height, the foot frames
    are level, and every collider of a foot touches the same plane (H1: heel, toe and toe-bar capsules)."""
    m, data = robot.model, default_pose_data(robot)
    kb = robot.spec.key_bodies
    pose = by_joint(robot, robot.spec.default_pos)
    side = ("left_", "right_") if robot.spec.name == "h1" else ("Left_", "Right_")
    pitch = ("hip_pitch", "knee", "ankle") if robot.spec.name == "h1" else ("Hip_Pitch", "Knee_Pitch", "Ankle_Pitch")
    for prefix, foot in zip(side, (kb.left_foot, kb.right_foot), strict=True):
        assert sum(pose[prefix + p] for p in pitch) == pytest.approx(0.0)  # torso upright over flat feet
        assert pose[prefix + pitch[1]] > 0.2  # knees bent
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, foot)
        assert data.xmat[body].reshape(3, 3)[2, 2] == pytest.approx(1.0, abs=1e-9)
        lows = [geom_lowest_z(m, data, g) for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_contype[g]]
        assert abs(min(lows)) < 2 * MM, foot
        assert max(lows) - min(lows) < MM, foot


def test_gains_and_limits_are_the_documented_values(h1, t1):
    """H1: IsaacLab H1_CFG gains, Unitree URDF velocities. T1: Booster's gains, booster_gym URDF velocities.
    The action scale is 0.25 · effort / Kp."""
    expected = [
        (h1, {"left_hip_yaw": (150, 5, 23), "left_hip_pitch": (200, 5, 23), "right_knee": (200, 5, 14),
             "left_ankle": (20, 4, 9), "torso": (200, 5, 23), "left_shoulder_roll": (40, 10, 9),
             "right_elbow": (40, 10, 20)}),
        (t1, {"AAHead_yaw": (10, 1, 12.56), "Left_Shoulder_Pitch": (50, 1, 18.84), "Waist": (200, 5, 10.88),
             "Right_Hip_Pitch": (200, 5, 12.5), "Left_Hip_Roll": (200, 5, 10.9), "Left_Knee_Pitch": (200, 5, 11.7),
             "Right_Ankle_Pitch": (50, 1, 18.8), "Left_Ankle_Roll": (50, 1, 12.4)}),
    ]
    for robot, joints in expected:
        spec = robot.spec
        kp, kd, vel = by_joint(robot, spec.kp), by_joint(robot, spec.kd), by_joint(robot, spec.velocity_limit)
        for name, values in joints.items():
            assert (kp[name], kd[name], vel[name]) == values, name
        assert spec.action.rule == "effort_over_kp" and spec.action.scale == 0.25
        np.testing.assert_allclose(spec.action_scale, 0.25 * spec.effort_limit / spec.kp)
    assert by_joint(h1, h1.spec.action_scale)["left_knee"] == pytest.approx(0.375)
    assert by_joint(t1, t1.spec.action_scale)["Left_Knee_Pitch"] == pytest.approx(0.075)


# ---------------------------------------------------------------------------------------------- downstream
def test_training_model_has_one_pd_actuator_per_joint(robot):
    sim = build_sim_model(robot)
    m, spec = sim.model, robot.spec
    assert m.nu == spec.num_joints
    np.testing.assert_array_equal(m.actuator_forcerange, np.stack([-spec.effort_limit, spec.effort_limit], 1))
    # the default "dc-motor" actuators (MuJoCo dcmotor gainprm: R, K, .., .., kp, ki, kd, Vmax): the spec's PD
    # gains, stall torque K·Vmax/R at the effort limit and no-load speed Vmax/K at the velocity limit
    r, k, kp, kd, vmax = (m.actuator_gainprm[:, i] for i in (0, 1, 4, 6, 7))
    np.testing.assert_allclose(kp, spec.kp)
    np.testing.assert_allclose(kd, spec.kd)
    np.testing.assert_allclose(k * vmax / r, spec.effort_limit)
    np.testing.assert_allclose(vmax / k, spec.velocity_limit)
    clamped = build_sim_model(robot, actuator="clamped").model  # position actuators
    np.testing.assert_allclose(clamped.actuator_gainprm[:, 0], spec.kp)
    np.testing.assert_allclose(clamped.actuator_biasprm[:, 2], -spec.kd)
    np.testing.assert_array_equal(m.dof_armature[robot.dof_addr], [j.armature for j in spec.joints])


def test_synthetic_motions_keep_the_feet_on_the_ground(robot):
    clips = synthesize_default_motions(robot)
    assert [c.name for c in clips] == list(DEFAULT_MOTION_NAMES)
    lower, upper = robot.joint_limits.T
    for clip in clips:
        assert clip.joint_pos.shape == (clip.num_frames, robot.spec.num_joints)
        assert all(np.all(np.isfinite(a)) for a in (clip.root_pos, clip.root_quat, clip.joint_pos))
        assert np.all(clip.joint_pos >= lower - 1e-9) and np.all(clip.joint_pos <= upper + 1e-9), clip.name
        feet = forward_kinematics(robot, clip).foot_z  # (T, 2): left, right
        double = np.all(feet < CM, axis=1)
        assert np.all(np.abs(feet[double]) < CM), clip.name
        assert np.all(np.abs(feet.min(axis=1)) < CM), clip.name  # a stance foot is always down
        if clip.name == "synthetic/step_in_place":
            assert feet[:, 0].max() > 2 * CM and feet[:, 1].max() > 2 * CM
        else:
            assert double.all(), clip.name


def test_h1_lafan1_csvs_import_and_stand_on_the_ground(h1):
    """The LAFAN1 H1 CSVs (headerless, root 7 + 19 joints, 30 fps) import for the h1 spec with the feet on
    the ground; the README measured 0.1-3.6 % joint-limit violations on the Menagerie limits."""
    files = sorted(LAFAN1_H1.glob("*.csv"))
    if not files:
        pytest.skip(f"no LAFAN1 H1 CSVs in {LAFAN1_H1}")
    report = []
    for path in files:
        with path.open() as f:
            assert len(f.readline().split(",")) == 26
        source = get_registry().motion_source_for(path)
        _, _, (imported,) = import_file(path, h1, source=source, fps=30.0, control_hz=50.0, cache=None)
        median_foot = float(np.median(imported.bodies.lowest_foot_z))
        pct = imported.report.limit_violation_pct
        report.append(f"{path.stem}: {imported.report.frames} frames, median lowest foot {median_foot * 100:+.2f} cm, "
                      f"{pct:.2f} % limit violations (worst {imported.report.worst_joint})")
        assert imported.report.fps == 30.0 and imported.clip.joint_pos.shape[1] == 19
        assert -3 * CM < median_foot < 4 * CM, path.name
        assert pct < 5.0, path.name
    print("\n".join(report))


def test_environment_rollout(robot):
    """20 control steps of random actions: finite observations with the documented dimensions."""
    env = HumanoidEnv(robot, EnvConfig(num_envs=2, backend="mujoco", threads=2))
    n, bodies = robot.spec.num_joints, len(robot.body_names)
    expected = {"state": 2 * n + 6, "last_action": n, "privileged_state": 1 + 3 * (bodies - 1) + 12 * bodies}
    assert {k: env.observation_dims[k] for k in expected} == expected
    obs = env.reset()
    generator = torch.Generator().manual_seed(0)
    for _ in range(20):
        obs = env.step(2 * torch.rand(2, n, generator=generator) - 1).obs
    for key, value in obs.items():
        assert value.shape == (2, env.observation_dims[key]) and torch.isfinite(value).all(), key
