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

if TYPE_CHECKING:  # importing mujoco (the robot model does too) must wait for choose_gl()
    import mujoco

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


#: Edge of the grid cell in which a mesh's vertices merge for rendering (`simplified_meshes`): about 1.5 px
#: of the default 480×360 view at 3 m (7 mm a pixel), no difference to the eye, and it cuts G1's 393k
#: triangles to 33k: triangles are what OSMesa's CPU rasteriser spends its time on.
MESH_CELL_M = 0.01
#: Meshes this small are kept as they are: merging gains nothing and could flatten them.
MIN_FACES_TO_SIMPLIFY = 500


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: every vertex moves to the mean of those in its `cell`-sized grid cube, and faces
    that collapse (two corners in one cube) or repeat are dropped. Shape moves by under a cell; winding
    (hence the outward normal) of the kept faces is unchanged."""
    keys = np.floor(vertices / cell).astype(np.int64)
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.ravel()
    counts = np.bincount(cluster)
    merged = np.zeros((counts.size, 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    f = cluster[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return merged, f[np.sort(first)]


def simplified_meshes(robot: RobotModel, cell: float = MESH_CELL_M) -> mujoco.MjSpec:
    """The robot's MJCF as an MjSpec whose meshes are clustered to `cell` (`cluster_vertices`), for offscreen
    renders. The compiled model's vertices sit in each mesh's inertial frame; they are mapped back to the
    file's frame (mesh_quat, mesh_pos) so that the geoms' placements in the MJCF stay right."""
    import mujoco

    compiled = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    for i, mesh in enumerate(spec.meshes):
        v0, nv = compiled.mesh_vertadr[i], compiled.mesh_vertnum[i]
        f0, nf = compiled.mesh_faceadr[i], compiled.mesh_facenum[i]
        if nf < MIN_FACES_TO_SIMPLIFY or compiled.mesh_texcoordnum[i]:  # small, or textured: kept
            continue
        rotation = np.empty(9)
        mujoco.mju_quat2Mat(rotation, compiled.mesh_quat[i])
        vertices = compiled.mesh_vert[v0:v0 + nv] @ rotation.reshape(3, 3).T + compiled.mesh_pos[i]
        merged, faces = cluster_vertices(vertices, compiled.mesh_face[f0:f0 + nf], cell)
        if len(faces) < 4:
            continue
        mesh.file, mesh.scale = "", [1.0, 1.0, 1.0]
        mesh.uservert, mesh.userface = merged.ravel().tolist(), faces.ravel().tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # a clustered surface need not be closed
    if not any(g.type == mujoco.mjtGeom.mjGEOM_PLANE for g in spec.worldbody.geoms):
        _add_checker_floor(spec)
    return spec


def _add_checker_floor(spec: mujoco.MjSpec) -> None:
    """A checkered floor (0.5 m squares): with shadows off, it is what shows how the robot moves over the
    ground and whether it lies on it. A texture costs a CPU rasteriser next to nothing; triangles cost it."""
    import mujoco

    texture = spec.add_texture(name="ufo_floor", type=mujoco.mjtTexture.mjTEXTURE_2D,
                               builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=64, height=64)
    texture.rgb1, texture.rgb2 = [0.32, 0.36, 0.42], [0.22, 0.25, 0.3]
    material = spec.add_material(name="ufo_floor", texrepeat=[1.0, 1.0])
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ufo_floor"
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], material="ufo_floor")


def require_mp4_encoder(out: Path) -> None:
    """VideoError unless imageio can write `out` as MP4: without imageio-ffmpeg it falls back to a plugin
    that writes no MP4 (seen: a TIFF named .mp4)."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError as e:
        raise VideoError(f"writing {out.name} needs an MP4 encoder: pip install imageio-ffmpeg") from e


class VideoRenderer:
    """One offscreen renderer of a robot, for every frame of every video it writes: creating one compiles the
    model, uploads its meshes and opens a GL context. Set for speed on CPU rasterisers (OSMesa): meshes
    clustered (`simplified_meshes`), no multisampling, shadows, reflections, skybox or haze; the picture a
    reviewer needs (pose, contacts with the floor) stays. The OpenGL platform is MUJOCO_GL (`choose_gl`)."""

    def __init__(self, robot: RobotModel, *, width: int = 480, height: int = 360, distance: float = 3.0,
                 azimuth: float = 135.0, elevation: float = -18.0) -> None:
        import mujoco

        from ufo_core.sim.model_builder import build_sim_model

        self.model = build_sim_model(robot, for_training=False, spec=simplified_meshes(robot)).model
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.model.vis.quality.offsamples = 0
        self.data = mujoco.MjData(self.model)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = int(self.model.body_rootid[1])
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        try:
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        except Exception as e:  # mujoco raises FatalError, RuntimeError, OSError or ImportError, by GL platform
            raise VideoError(f"no offscreen OpenGL platform (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')}: "
                             f"{type(e).__name__}: {e}); set MUJOCO_GL to egl (NVIDIA) or osmesa (apt-get install "
                             "libosmesa6)") from e
        flags = self._renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_HAZE):
            flags[flag] = 0

    def frame(self, qpos: np.ndarray) -> np.ndarray:
        """The (height, width, 3) image of the robot at generalised positions `qpos`."""
        import mujoco

        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, self.camera)
        return self._renderer.render()

    def write(self, qpos: np.ndarray | list[np.ndarray], out: Path, *, fps: float) -> Path:
        """Render a (T, nq) trajectory to the MP4 `out`, with a progress bar of frames. Several trajectories of
        equal length (e.g. a rollout and its reference) play side by side, each with its own camera."""
        import imageio.v2 as imageio

        from ufo_core.progress import progress_bar

        require_mp4_encoder(out)
        panels = [np.asarray(q) for q in (qpos if isinstance(qpos, list) else [qpos])]
        if len({p.shape[0] for p in panels}) != 1:
            raise ValueError(f"side-by-side trajectories must have equal length, got {[p.shape[0] for p in panels]}")
        out.parent.mkdir(parents=True, exist_ok=True)
        frames = panels[0].shape[0]
        with (progress_bar(f"rendering {out.name}", frames, unit="frames") as advance,
              atomic_output(out) as partial,
              imageio.get_writer(partial, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                 macro_block_size=8) as writer):
            for t in range(frames):
                writer.append_data(np.concatenate([self.frame(p[t]) for p in panels], axis=1))
                advance(1)
        return out

    def close(self) -> None:
        """Free the GL context now: one left to interpreter shutdown prints a ctypes error."""
        self._renderer.close()

    def __enter__(self) -> VideoRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_qpos(robot: RobotModel, qpos: np.ndarray | list[np.ndarray], out: Path, *, fps: float,
                width: int = 480, height: int = 360, **camera: float) -> Path:
    """Render one video (`VideoRenderer.write`) with a renderer of its own; returns the MP4 path. `camera`:
    distance, azimuth, elevation."""
    require_mp4_encoder(out)  # before the seconds of set-up
    with VideoRenderer(robot, width=width, height=height, **camera) as renderer:
        return renderer.write(qpos, out, fps=fps)
