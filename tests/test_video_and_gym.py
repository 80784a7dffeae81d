"""Offscreen video through a real `ufo sim render` process, and the gymnasium face against gymnasium's own
environment checker and spaces."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from ufo_robots.g1 import g1_spec

from ufo_core.env.config import DomainRandomization, EnvConfig
from ufo_core.env.gym import GymVectorEnv
from ufo_core.env.humanoid import HumanoidEnv
from ufo_core.robot.model import RobotModel
from ufo_core.sim.video import offscreen_platform

needs_gl = pytest.mark.skipif(offscreen_platform() is None and "MUJOCO_GL" not in os.environ,
                              reason="no offscreen OpenGL (apt-get install libosmesa6 or libegl1) and no MUJOCO_GL")


@needs_gl
def test_render_writes_a_playable_mp4(tmp_path):
    import imageio.v2 as imageio

    out = tmp_path / "clip.mp4"
    result = subprocess.run([sys.executable, "-m", "ufo_core", "sim", "render", "--out", str(out), "--clip",
                             "synthetic/wave", "--seconds", "0.2", "--width", "96", "--height", "64"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    reader = imageio.get_reader(out)
    frames = [reader.get_data(i) for i in range(reader.count_frames())]
    assert len(frames) == 11  # 0.2 s at 50 Hz, both ends
    assert frames[0].shape[:2] == (64, 96)
    assert frames[0].std() > 5  # a robot on a floor, not a blank image


def test_the_chosen_gl_platform_never_breaks_a_command_that_may_render(tmp_path):
    """`ufo eval` picks MUJOCO_GL before it imports mujoco. A platform whose library is missing (OSMesa on a
    machine with only EGL, seen) used to fail inside `import mujoco`, so even a wrong run folder ended in a
    traceback; now the command reaches its own check and says what is wrong."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run([sys.executable, "-m", "ufo_core", "eval", str(tmp_path / "no-such-run")],
                            capture_output=True, text=True, timeout=300, env={**env, "COLUMNS": "300"})
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "no-such-run" in result.stderr + result.stdout


def test_render_without_an_mp4_encoder_says_so_and_writes_nothing(tmp_path, monkeypatch):
    from ufo_core.sim.video import VideoError, render_qpos

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # how Python marks a package as not importable
    robot = RobotModel.load(g1_spec())
    out = tmp_path / "clip.mp4"
    with pytest.raises(VideoError, match="pip install imageio-ffmpeg"):
        render_qpos(robot, np.tile(robot.model.qpos0, (3, 1)), out, fps=50.0)
    assert list(tmp_path.iterdir()) == []


@needs_gl
def test_a_render_that_fails_at_the_end_leaves_no_partial_video(tmp_path):
    """Every frame is encoded, then the finished file cannot take its name (a folder has it): the error
    propagates and the partial file is gone, so no half-written video is ever left under any name. (`ufo sim
    render` refuses a folder up front; the library call shows the clean-up.)"""
    taken = tmp_path / "clip.mp4"
    taken.mkdir()
    script = ("import sys, numpy as np; from pathlib import Path\n"
              "from ufo_core.sim.video import choose_gl; choose_gl()\n"
              "from ufo_robots.g1 import g1_spec; from ufo_core.robot.model import RobotModel\n"
              "from ufo_core.sim.video import render_qpos\n"
              "robot = RobotModel.load(g1_spec())\n"
              "render_qpos(robot, np.tile(robot.model.qpos0, (3, 1)), Path(sys.argv[1]), fps=50.0, width=64, "
              "height=48)\n")
    result = subprocess.run([sys.executable, "-c", script, str(taken)], capture_output=True, text=True, timeout=300)
    assert result.returncode != 0 and "IsADirectoryError" in result.stderr, result.stderr[-2000:]
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"] and not any(taken.iterdir())
    cli = subprocess.run([sys.executable, "-m", "ufo_core", "sim", "render", "--out", str(taken)],
                         capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "400"})
    assert cli.returncode != 0 and "is a folder" in cli.stderr + cli.stdout and "Traceback" not in cli.stderr


@pytest.fixture(scope="module")
def gym_env() -> GymVectorEnv:
    cfg = EnvConfig(num_envs=3, backend="mujoco", threads=2, episode_s=0.1, domain_rand=DomainRandomization.off())
    return GymVectorEnv(HumanoidEnv(RobotModel.load(g1_spec()), cfg))


def test_gym_spaces_and_autoreset(gym_env):
    obs, _ = gym_env.reset(seed=3)
    assert gym_env.observation_space.contains({k: v.astype(np.float32) for k, v in obs.items()})
    assert obs["privileged_state"].shape == (3, 463)
    action = gym_env.action_space.sample()
    for _ in range(5):  # 0.1 s episodes: 5 steps, then the same-step autoreset
        obs, reward, terminated, truncated, infos = gym_env.step(action)
    assert truncated.all() and not terminated.any()
    assert np.all(reward == 0)
    assert infos["_final_obs"].all() and infos["final_obs"][0]["state"].shape == (64,)
    assert np.count_nonzero(obs["last_action"]) == 0  # the new episodes start with a zero last action
    assert set(infos["aux"]) >= {"torques", "slippage"}


def test_gym_reset_seed_is_reproducible(gym_env):
    gym_env.reset(seed=11)
    first = gym_env.step(np.full((3, 29), 0.1, np.float32))[0]
    gym_env.reset(seed=11)
    second = gym_env.step(np.full((3, 29), 0.1, np.float32))[0]
    for key in first:
        np.testing.assert_array_equal(first[key], second[key])


def test_clustered_meshes_keep_the_robots_shape_with_far_fewer_triangles():
    """The rendering model's meshes (vertices merged in 1 cm cells): at a random pose every mesh geom's world
    bounding box stays within a cell of the original's, with at least 5x fewer triangles in all."""
    import mujoco

    from ufo_core.sim.video import MESH_CELL_M, simplified_meshes

    robot = RobotModel.load(g1_spec())
    original = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    light = simplified_meshes(robot).compile()
    assert light.nmesh == original.nmesh and light.nmeshface * 5 < original.nmeshface
    qpos = original.qpos0.copy()
    qpos[7:] += np.random.default_rng(0).uniform(-0.4, 0.4, original.nq - 7)
    boxes = []
    for model in (original, light):
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        box = {}
        for g in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
            i = model.geom_dataid[g]
            vertices = model.mesh_vert[model.mesh_vertadr[i]:model.mesh_vertadr[i] + model.mesh_vertnum[i]]
            world = data.geom_xpos[g] + vertices @ data.geom_xmat[g].reshape(3, 3).T
            box[int(model.geom_bodyid[g]), int(i)] = np.concatenate([world.min(0), world.max(0)])  # by body, mesh
        boxes.append(box)
    assert boxes[0].keys() == boxes[1].keys() and len(boxes[0]) > 30  # the render model adds a floor geom
    worst = max(np.abs(boxes[0][g] - boxes[1][g]).max() for g in boxes[0])
    assert worst < MESH_CELL_M


def test_cluster_vertices_merges_within_a_cell_and_keeps_winding():
    from ufo_core.sim.video import cluster_vertices

    # two triangles of a square, and a sliver whose two near corners fall in one 1 cm cell
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.001, 0, 0], [0.5, 0.5, 0.5]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5]])
    merged, kept = cluster_vertices(vertices, faces, 0.01)
    assert len(merged) == 5 and len(kept) == 2  # the sliver collapsed
    normals = np.cross(merged[kept[:, 1]] - merged[kept[:, 0]], merged[kept[:, 2]] - merged[kept[:, 0]])
    assert np.all(normals[:, 2] > 0)  # the square still faces +z
