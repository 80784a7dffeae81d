"""Motion and goal files for `ufo deploy --source file:` and `goal:`: read and checked by training's own code.

The readers are training's (`ufo_core.motion.readers`: CSV, NPZ, pickle with its restricted unpickler) and so
are the checks (`ufo_core.motion.validate`: shapes, joint names or count, finite values, unit quaternions,
frame rate, root height), against the export contract's robot. Both need numpy and nothing of training's
stack (no torch, no pydantic robot spec, no MuJoCo model), so they run on a robot's computer. A file that
training imports plays here as the clip training saw, with the same quaternion order and joint order, and
a file training refuses is refused here with the same message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ufo_core.deploy.contract import Contract
from ufo_core.errors import MotionDataError
from ufo_core.motion.clip import RawMotion
from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.motion.validate import check_root_height, checked_arrays, frame_rate

READERS = {suffix: reader for reader in (CsvSource(), NpzSource(), PickleSource()) for suffix in reader.suffixes}


def read_frames(path: str | Path, contract: Contract, *, fps: float | None = None,
                standing_height: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(root_pos, root_quat w x y z unit, joint_pos in the contract's order, fps) of a motion clip.

    `fps` is a fallback for files that state no rate, refused when it contradicts the file's own.
    `standing_height` (the deploy model's) enables training's root height check. `path` may end in `:KEY` to
    pick one clip of a multi-clip pickle, as training names them `<file stem>:<key>`."""
    raw = _read(path, contract, fps)
    root_pos, root_quat, joint_pos = checked_arrays(raw, contract.robot)
    rate = frame_rate(raw)
    if standing_height is not None:
        check_root_height(raw, contract.robot.name, standing_height)
    return root_pos, root_quat, joint_pos, rate


def read_poses(path: str | Path, contract: Contract) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root_pos, root_quat, joint_pos) of a goal file: the same layouts and checks as a clip, but one pose
    is enough, no frame rate is needed (each pose is held) and any root height is allowed (a pose may lie)."""
    return checked_arrays(_read(path, contract, None), contract.robot, min_frames=1)


def _read(path: str | Path, contract: Contract, fps: float | None) -> RawMotion:
    file, key = _locate(Path(path))
    reader = READERS.get(file.suffix.lower())
    if reader is None:
        raise MotionDataError(file, f"unknown motion format '{file.suffix}': --source file: and goal: read the "
                                    f"files training reads ({', '.join(READERS)}; docs/data.md)")
    raws = reader.read(file, contract.robot, fps=fps)
    if key is None and len(raws) == 1:
        return raws[0]
    names = [r.name.partition(":")[2] or r.name for r in raws]
    if key is None or key not in names:
        what = f"has no clip '{key}'" if key is not None else f"holds {len(raws)} clips"
        raise MotionDataError(file, f"{what}: play one as file:{file}:KEY, KEY one of {names}")
    return raws[names.index(key)]


def _locate(path: Path) -> tuple[Path, str | None]:
    """The file, and the clip key of a `FILE.pkl:KEY` argument."""
    if path.is_file():
        return path, None
    head, sep, key = str(path).rpartition(":")
    if sep and key and Path(head).is_file():
        return Path(head), key
    if path.is_dir():
        raise MotionDataError(path, "is a folder; --source file: and goal: take one motion file")
    raise MotionDataError(path, f"no such file (--source file:PATH and goal:PATH take a motion file: "
                                f"{', '.join(READERS)})")
