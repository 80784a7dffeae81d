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
from ufo_core.errors import MotionDataError, shorten
from ufo_core.motion.clip import RawMotion, RobotJoints
from ufo_core.motion.readers.limits import (
    INFLATION_FLOOR,
    MAX_INFLATION,
    ArrayBudget,
    regular_file_size,
)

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
            raise MotionDataError(path, f"unknown NPZ layout (keys {shorten(sorted(arrays))}); {LAYOUTS}")
        names = [shorten(str(n)) for n in arrays["joint_names"].reshape(-1)] if "joint_names" in arrays else None
        file_fps = _fps(path, arrays["fps"]) if "fps" in arrays else None
        time = _get(path, arrays, "time", ndim=1, layout="RobotState") if "time" in arrays else None
        # the file's own rate and the caller's are kept apart: validation decides which holds (the file's)
        return [RawMotion(name=path.stem, path=path, root_pos=root_pos, root_quat=root_quat, joint_pos=joint_pos,
                          fps=file_fps, given_fps=fps, joint_names=names, time=time)]


def _load(path: Path) -> dict[str, np.ndarray]:
    """Every array of the archive, each read only after its header's shape and dtype, and its member's
    inflation, fit the readers' memory budget (`limits`): an NPZ header can declare any shape, and a few MB
    of zip can inflate to gigabytes."""
    regular_file_size(path)
    budget = ArrayBudget()
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
            for member in members:  # every member's declared size first: nothing is read before all fit
                what = f"array '{shorten(member.filename.removesuffix('.npy'), 60)}'"
                inflated, packed = member.file_size, max(member.compress_size, 1)
                if inflated > INFLATION_FLOOR and inflated > MAX_INFLATION * packed:
                    raise MotionDataError(path, f"{what} inflates {member.compress_size:,} bytes to "
                                                f"{member.file_size:,} (more than {MAX_INFLATION}x): a zip bomb, "
                                                "not motion data")
                with archive.open(member) as fh:
                    shape, dtype = _header(path, fh, what)
                budget.check(path, shape, dtype.itemsize, what)
            for member in members:
                with archive.open(member) as fh:
                    arrays[member.filename.removesuffix(".npy")] = np.lib.format.read_array(fh, allow_pickle=False)
    except (zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise MotionDataError(path, f"truncated or corrupt NPZ: not a zip archive ({shorten(str(exc))}); "
                                    "re-export or re-download the file") from None
    except (ValueError, EOFError, OSError, NotImplementedError, RuntimeError) as exc:
        raise MotionDataError(path, f"truncated or corrupt NPZ ({type(exc).__name__}: {shorten(str(exc))}); "
                                    "re-export or re-download the file") from None
    return arrays


def _header(path: Path, fh, what: str) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) from an .npy member's header, refusing object arrays (they hold pickles)."""
    version = np.lib.format.read_magic(fh)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = read(fh)
    if dtype.hasobject:
        raise MotionDataError(path, f"{what} contains pickled objects, which ufo does not load from NPZ files")
    return shape, dtype


def _get(path: Path, arrays: dict[str, np.ndarray], key: str, *, ndim: int, layout: str) -> np.ndarray:
    if key not in arrays:
        raise MotionDataError(path, f"key '{key}' missing (keys {shorten(sorted(arrays))}); the {layout} layout "
                                    f"needs it: {LAYOUTS}", column=key)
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
