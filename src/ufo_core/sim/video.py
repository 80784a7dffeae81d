"""Offscreen video of a robot: MuJoCo's renderer (EGL on GPU machines, OSMesa on CPU ones) to MP4.

Rendering uses the full model with visual meshes; the training model's qpos layout is the same, so any
trajectory of generalised positions from the environment or a motion clip can be shown.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ufo_core.robot.model import RobotModel


def render_qpos(robot: RobotModel, qpos: np.ndarray, out: Path, *, fps: float, width: int = 640,
                height: int = 480, distance: float = 3.0, azimuth: float = 135.0, elevation: float = -18.0) -> Path:
    """Render a (T, nq) trajectory with a camera following the root; returns the MP4 path. The OpenGL
    platform is MUJOCO_GL, defaulted by `ufo_core` before MuJoCo loads (EGL with an NVIDIA device, else OSMesa)."""
    import imageio.v2 as imageio
    import mujoco

    from ufo_core.sim.model_builder import build_sim_model

    model = build_sim_model(robot, for_training=False).model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = int(model.body_rootid[1])
    camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
    out.parent.mkdir(parents=True, exist_ok=True)
    renderer = mujoco.Renderer(model, height=height, width=width)
    try:
        with imageio.get_writer(out, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
            for frame in qpos:
                data.qpos[:] = frame
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera)
                writer.append_data(renderer.render())
    finally:
        renderer.close()  # one left to interpreter shutdown prints a ctypes error
    return out
