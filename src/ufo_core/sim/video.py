"""Offscreen video of a robot: MuJoCo's renderer (EGL on GPU machines, OSMesa or Mesa's EGL on CPU ones) to MP4.

Rendering uses the full model with visual meshes; the training model's qpos layout is the same, so any
trajectory of generalised positions from the environment or a motion clip can be shown.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ufo_core.atomic import atomic_output
from ufo_core.errors import UfoError

if TYPE_CHECKING:  # importing the robot model imports mujoco, which must wait for choose_gl()
    from ufo_core.robot.model import RobotModel


class VideoError(UfoError):
    """No video can be written here: no MP4 encoder or no offscreen OpenGL platform. Callers that also write
    numbers and plots (`ufo eval`, `ufo prompt`) report it and go on."""


def offscreen_platform() -> str | None:
    """The OpenGL platform offscreen rendering can use here, by the libraries the machine has: EGL with an
    NVIDIA device, else OSMesa, else EGL (Mesa's renders surfaceless on the CPU), else None. Checked by library
    name because asking PyOpenGL for a missing platform fails inside `import mujoco` itself, not at render."""
    has_egl = ctypes.util.find_library("EGL") is not None
    if has_egl and os.path.exists("/dev/nvidia0"):
        return "egl"
    if ctypes.util.find_library("OSMesa") is not None:
        return "osmesa"
    return "egl" if has_egl else None


def choose_gl() -> str | None:
    """Set MUJOCO_GL for offscreen rendering unless the user did (`offscreen_platform`); returns it, or None
    where no platform exists (mujoco then imports as usual and a render raises VideoError). MuJoCo reads it
    when `mujoco` is first imported, so call this before anything imports mujoco (`ufo sim render`, `ufo
    eval` and `ufo prompt` do); it is not set globally because importing mujoco with a platform whose library
    is missing fails, even for work that never renders."""
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        raise RuntimeError("mujoco was imported before MUJOCO_GL was chosen; set MUJOCO_GL=egl or osmesa "
                           "in the environment, or call ufo_core.sim.video.choose_gl() first")
    platform = offscreen_platform()
    if platform is not None:
        os.environ["MUJOCO_GL"] = platform
        os.environ.setdefault("PYOPENGL_PLATFORM", platform)
    return platform


def render_qpos(robot: RobotModel, qpos: np.ndarray | list[np.ndarray], out: Path, *, fps: float,
                width: int = 640, height: int = 480, distance: float = 3.0, azimuth: float = 135.0,
                elevation: float = -18.0) -> Path:
    """Render a (T, nq) trajectory with a camera following the root; returns the MP4 path. Several trajectories
    of equal length (e.g. a rollout and its reference) play side by side, each `width` wide with its own
    camera. The OpenGL platform is MUJOCO_GL (see `choose_gl`)."""
    import imageio.v2 as imageio
    import mujoco

    from ufo_core.sim.model_builder import build_sim_model

    try:  # without it imageio falls back to a plugin that writes no MP4 (seen: a TIFF named .mp4)
        import imageio_ffmpeg  # noqa: F401
    except ImportError as e:
        raise VideoError(f"writing {out.name} needs an MP4 encoder: pip install imageio-ffmpeg") from e
    panels = [np.asarray(q) for q in (qpos if isinstance(qpos, list) else [qpos])]
    if len({p.shape[0] for p in panels}) != 1:
        raise ValueError(f"side-by-side trajectories must have equal length, got {[p.shape[0] for p in panels]}")
    model = build_sim_model(robot, for_training=False).model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = int(model.body_rootid[1])
    camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # mujoco raises FatalError, RuntimeError, OSError or ImportError, by GL platform
        raise VideoError(f"no offscreen OpenGL platform for {out.name} (MUJOCO_GL="
                         f"{os.environ.get('MUJOCO_GL', 'unset')}: {type(e).__name__}: {e}); set MUJOCO_GL to egl "
                         "(NVIDIA) or osmesa (apt-get install libosmesa6)") from e
    try:
        with atomic_output(out) as partial, imageio.get_writer(partial, format="FFMPEG", fps=fps, codec="libx264",
                                                               quality=7, macro_block_size=8) as writer:
            for t in range(panels[0].shape[0]):
                images = []
                for panel in panels:
                    data.qpos[:] = panel[t]
                    mujoco.mj_forward(model, data)
                    renderer.update_scene(data, camera)
                    images.append(renderer.render())
                writer.append_data(np.concatenate(images, axis=1))
    finally:
        renderer.close()  # one left to interpreter shutdown prints a ctypes error
    return out
