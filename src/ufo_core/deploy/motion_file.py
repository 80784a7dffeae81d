"""Motion and goal files for `ufo deploy --source file:` and `goal:`: read and checked by training's own code.

The readers are training's (`ufo_core.motion.readers`: CSV, NPZ, pickle with its restricted unpickler) and so
are the checks (`ufo_core.motion.validate`: shapes, joint names or count, finite values, unit quaternions,
frame rate, root height), against the export contract's robot. Both need numpy and nothing of training's
stack (no torch, no pydantic robot spec, no MuJoCo model), so they run on a robot's computer. A file that
training imports plays here as the clip training saw, with the same quaternion order and joint order, and
a file training refuses is refused here with the same message.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from ufo_core.deploy.contract import Contract
from ufo_core.errors import MotionDataError
from ufo_core.motion.clip import RawMotion
from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.motion.validate import check_root_height, checked_arrays, frame_rate

GOALS_FORMAT, GOALS_FORMAT_VERSION = "goal-poses", 1  # ufo_core.eval.goals' file (that module needs pydantic)


@cache
def readers() -> dict[str, Any]:
    """Suffix → motion reader: the registry's where it can be imported, else the core's built-in ones."""
    try:
        from ufo_core.registry import get_registry
    except ImportError:  # the lean install
        sources: list[Any] = [CsvSource(), NpzSource(), PickleSource()]
    else:
        sources = list(get_registry().items["motion_sources"].values())
    return {suffix.lower(): reader for reader in sources for suffix in reader.suffixes}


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
    is enough, no frame rate is needed (each pose is held) and any root height is allowed (a pose may lie). A
    `.json` file is a goal file of `ufo eval` (`goals.json`)."""
    raw = _read_goals_json(Path(path), contract) if str(path).lower().endswith(".json") else \
        _read(path, contract, None)
    return checked_arrays(raw, contract.robot, min_frames=1)


def _read_goals_json(path: Path, contract: Contract) -> RawMotion:
    """A `goal-poses` JSON file as a raw motion of its goals (joints in the robot's order, as eval writes them)."""
    try:
        data = json.loads(path.read_text(), parse_constant=lambda token: math.nan)
    except OSError as exc:
        raise MotionDataError(path, f"cannot read the goal file: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise MotionDataError(path, f"not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != GOALS_FORMAT \
            or data.get("format_version") != GOALS_FORMAT_VERSION:
        raise MotionDataError(path, f"not a '{GOALS_FORMAT}' file of version {GOALS_FORMAT_VERSION} (a goals.json "
                                    "written by `ufo eval`); a goal may also be any motion file training reads")
    goals = data.get("goals")
    if not isinstance(goals, list) or not goals:
        raise MotionDataError(path, "field 'goals': a non-empty list of goal poses")
    rows = []
    for i, g in enumerate(goals):
        try:
            rows.append((float(g["root_height"]), [float(v) for v in g["root_quat"]],
                         [float(v) for v in g["joint_pos"]]))
        except (KeyError, TypeError, ValueError) as exc:
            raise MotionDataError(path, f"field 'goals.{i}': needs root_height, root_quat (w, x, y, z) and "
                                        f"joint_pos numbers ({type(exc).__name__}: {exc})") from None
        if len(rows[-1][1]) != 4 or len(rows[-1][2]) != len(rows[0][2]):
            raise MotionDataError(path, f"field 'goals.{i}': root_quat needs 4 values and joint_pos as many as goal 0")
    root_pos = np.array([[0.0, 0.0, h] for h, _, _ in rows])
    return RawMotion(name=path.stem, path=path, root_pos=root_pos, root_quat=np.array([q for _, q, _ in rows]),
                     joint_pos=np.array([j for _, _, j in rows]), fps=None)


def _read(path: str | Path, contract: Contract, fps: float | None) -> RawMotion:
    file, key = _locate(Path(path))
    reader = readers().get(file.suffix.lower())
    if reader is None:
        raise MotionDataError(file, f"unknown motion format '{file.suffix}': --source file: and goal: read the "
                                    f"files training reads ({', '.join(readers())}; docs/data.md)")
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
                                f"{', '.join(readers())})")
