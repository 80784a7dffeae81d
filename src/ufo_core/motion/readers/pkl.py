"""Pickled motion files, loaded with the restricted unpickler (`safe_pickle`).

Layouts:
- MimicKit: a `Motion` object or a dict with `fps` and `frames` (T, 6 + n) = root position, root rotation as
  an exponential map, n joints.
- GMR: a dict with `fps`, `root_pos` (T, 3), `root_rot` (T, 4, x y z w), `dof_pos` (T, n).
- ufo_pkl (multi-motion): a dict of motion key -> dict with `root_trans_offset` (T, 3), `dof_pos` (T, n),
  `fps`, and `root_quat` (x y z w) or `pose_aa` (T, J, 3) whose entry 0 is the root's axis-angle. Each key is
  one clip, named `<file stem>:<key>`.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ufo_core import rotations
from ufo_core.errors import MotionDataError, shorten
from ufo_core.motion.clip import RawMotion, RobotJoints
from ufo_core.motion.readers.limits import regular_file_size
from ufo_core.motion.readers.safe_pickle import RecordStandIn, RefusedGlobal, safe_loads


class PickleSource:
    name: ClassVar[str] = "pkl"
    suffixes: ClassVar[tuple[str, ...]] = (".pkl", ".pickle")

    def read(self, path: Path, robot: RobotJoints, *, fps: float | None = None) -> list[RawMotion]:
        regular_file_size(path)
        try:
            obj = safe_loads(path.read_bytes())
        except RefusedGlobal as exc:
            raise MotionDataError(path, str(exc)) from None
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
                KeyError) as exc:
            raise MotionDataError(path, f"truncated or corrupt pickle ({type(exc).__name__}: "
                                        f"{shorten(str(exc))})") from None
        if isinstance(obj, RecordStandIn):
            obj = obj.__dict__
        if not isinstance(obj, dict):
            raise MotionDataError(path, f"expected a dict or a MimicKit Motion at the top, found {type(obj).__name__}")
        if "frames" in obj:
            return [_mimickit(path, path.stem, obj, fps)]
        if "root_pos" in obj and "dof_pos" in obj:
            return [_gmr(path, path.stem, obj, fps)]
        records = {k: v for k, v in obj.items() if isinstance(v, dict) and "root_trans_offset" in v}
        if records and len(records) == len(obj):
            bad = next((k for k in records if not isinstance(k, str)), None)
            if bad is not None:
                raise MotionDataError(path, f"motion key {shorten(bad, 40)} is not a string; ufo_pkl keys name "
                                            "the clips")
            return [_ufo_record(path, f"{path.stem}:{key}", rec, fps) for key, rec in records.items()]
        keys = [shorten(k, 40) for k in list(obj)[:8]]
        raise MotionDataError(path, f"unknown pickle layout (top-level keys {keys}); "
                                    "expected MimicKit (fps, frames), GMR (fps, root_pos, root_rot, dof_pos) or "
                                    "ufo_pkl (key -> root_trans_offset, dof_pos, fps)")


def _array(path: Path, record: dict, key: str, ndim: int) -> np.ndarray:
    value = record.get(key)
    if not isinstance(value, np.ndarray) or value.ndim != ndim or not np.issubdtype(value.dtype, np.number):
        shape = value.shape if isinstance(value, np.ndarray) else type(value).__name__
        raise MotionDataError(path, f"'{key}' must be a {ndim}-D numeric array, found {shape}", column=key)
    return value.astype(np.float64)


def _stated_fps(path: Path, record: dict) -> float | None:
    """The record's own `fps`; the caller's rate is kept apart (`RawMotion.given_fps`) and checked against it.
    Only a number or a one-element array is read: `np.asarray` of a pickled structure could expand it."""
    value = record.get("fps")
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.size == 1 and np.issubdtype(value.dtype, np.number):
        return float(value.reshape(-1)[0])
    if isinstance(value, int | float | np.number) and not isinstance(value, bool):
        return float(value)
    raise MotionDataError(path, f"'fps' must be a number, found {shorten(value, 40)}", column="fps")


def _mimickit(path: Path, name: str, record: dict[str, Any], fps: float | None) -> RawMotion:
    frames = _array(path, record, "frames", 2)
    if frames.shape[1] < 7:
        raise MotionDataError(path, f"'frames' has {frames.shape[1]} columns; MimicKit frames need 6 root values "
                                    "plus the joints", column="frames")
    return RawMotion(name=name, path=path, root_pos=frames[:, :3],
                     root_quat=rotations.from_axis_angle(frames[:, 3:6]), joint_pos=frames[:, 6:],
                     fps=_stated_fps(path, record), given_fps=fps)


def _gmr(path: Path, name: str, record: dict[str, Any], fps: float | None) -> RawMotion:
    return RawMotion(name=name, path=path, root_pos=_array(path, record, "root_pos", 2),
                     root_quat=rotations.xyzw_to_wxyz(_array(path, record, "root_rot", 2)),
                     joint_pos=_array(path, record, "dof_pos", 2), fps=_stated_fps(path, record), given_fps=fps)


def _ufo_record(path: Path, name: str, record: dict[str, Any], fps: float | None) -> RawMotion:
    if "root_quat" in record:
        quat = rotations.xyzw_to_wxyz(_array(path, record, "root_quat", 2))
    else:
        quat = rotations.from_axis_angle(_array(path, record, "pose_aa", 3)[:, 0])
    return RawMotion(name=name, path=path, root_pos=_array(path, record, "root_trans_offset", 2), root_quat=quat,
                     joint_pos=_array(path, record, "dof_pos", 2), fps=_stated_fps(path, record), given_fps=fps,
                     joint_names=_names(path, record.get("joint_names")))


def _names(path: Path, names: Any) -> list[str] | None:
    """Joint names as strings; anything else is refused (its `str()` could be exponentially long)."""
    if names is None:
        return None
    items = list(names.reshape(-1)) if isinstance(names, np.ndarray) else names
    if not isinstance(items, list | tuple) or not all(isinstance(n, str) for n in items):
        raise MotionDataError(path, f"'joint_names' must be a list of strings, found {shorten(names, 60)}",
                              column="joint_names")
    return [str(n) for n in items]
