"""NPZ motion files, read with `allow_pickle=False` (an NPZ can smuggle pickles; ufo never loads them).

Two layouts:
- RobotState NPZ: `root_pos` (T, 3), `root_quat` (T, 4, x y z w) or `root_rot` (same), `dof_pos` (T, n),
  optional `joint_names` (n,), and `fps` or `time` (T,).
- mjlab NPZ (`csv_to_npz`): `fps`, `joint_pos` (T, n), `body_pos_w` (T, B, 3), `body_quat_w` (T, B, 4, w x y z);
  the root is body 0. Joints are in the model's joint order.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import ClassVar

import numpy as np

from ufo_core import rotations
from ufo_core.errors import MotionDataError
from ufo_core.motion.clip import RawMotion, RobotJoints

LAYOUTS = ("expected root_pos (T, 3) + root_quat or root_rot (T, 4, x y z w) + dof_pos (T, n), optionally "
           "joint_names and fps or time (RobotState), or fps + joint_pos (T, n) + body_pos_w (T, B, 3) + "
           "body_quat_w (T, B, 4, w x y z) (mjlab)")

class NpzSource:
    name: ClassVar[str] = "npz"
    suffixes: ClassVar[tuple[str, ...]] = (".npz",)

    def read(self, path: Path, robot: RobotJoints, *, fps: float | None = None) -> list[RawMotion]:
        arrays = _load(path)
        if {"body_pos_w", "body_quat_w"} & set(arrays):  # mjlab: the root is body 0
            root_pos = _get(path, arrays, "body_pos_w", ndim=3, layout="mjlab")[:, 0]
            root_quat = _get(path, arrays, "body_quat_w", ndim=3, layout="mjlab")[:, 0]
            joint_pos = _get(path, arrays, "joint_pos", ndim=2, layout="mjlab")
        elif {"root_pos", "root_quat", "root_rot", "dof_pos"} & set(arrays):  # RobotState
            key = "root_quat" if "root_quat" in arrays else "root_rot"
            root_pos = _get(path, arrays, "root_pos", ndim=2, layout="RobotState")
            root_quat = rotations.xyzw_to_wxyz(_get(path, arrays, key, ndim=2, layout="RobotState"))
            joint_pos = _get(path, arrays, "dof_pos", ndim=2, layout="RobotState")
        else:
            raise MotionDataError(path, f"unknown NPZ layout (keys {sorted(arrays)}); {LAYOUTS}")
        names = [str(n) for n in arrays["joint_names"].reshape(-1)] if "joint_names" in arrays else None
        file_fps = _fps(path, arrays["fps"]) if "fps" in arrays else None
        time = _get(path, arrays, "time", ndim=1, layout="RobotState") if "time" in arrays else None
        # the file's own rate and the caller's are kept apart: validation decides which holds (the file's)
        return [RawMotion(name=path.stem, path=path, root_pos=root_pos, root_quat=root_quat, joint_pos=joint_pos,
                          fps=file_fps, given_fps=fps, joint_names=names, time=time)]


def _load(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise MotionDataError(path, "contains pickled objects, which ufo does not load from NPZ files") from None
        raise MotionDataError(path, f"corrupt NPZ: {exc}") from None
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise MotionDataError(path, f"truncated or corrupt NPZ ({type(exc).__name__}: {exc}); re-export or "
                                    "re-download the file") from None


def _get(path: Path, arrays: dict[str, np.ndarray], key: str, *, ndim: int, layout: str) -> np.ndarray:
    if key not in arrays:
        raise MotionDataError(path, f"key '{key}' missing (keys {sorted(arrays)}); the {layout} layout needs it: "
                                    f"{LAYOUTS}", column=key)
    value = arrays[key]
    if value.ndim != ndim or not np.issubdtype(value.dtype, np.number):
        raise MotionDataError(path, f"key '{key}' has shape {value.shape} and dtype {value.dtype}; expected a "
                                    f"{ndim}-D numeric array", column=key)
    return value.astype(np.float64)


def _fps(path: Path, value: np.ndarray) -> float:
    rate = value.reshape(-1)
    if rate.size != 1 or not np.issubdtype(rate.dtype, np.number):
        raise MotionDataError(path, f"key 'fps' has shape {value.shape} and dtype {value.dtype}; expected one number",
                              column="fps")
    return float(rate[0])
