"""Content-addressed cache of imported motion files.

The key hashes everything the cached arrays depend on: the file's bytes, the reader, the fps given for files
that state none, the robot spec and its MJCF, the control rate and the cache format version (2: the clip's
velocities, differentiated at the source rate and smoothed, are stored with it; 3: the entry's SHA-256). An
entry is one uncompressed NPZ written to a temporary name and renamed into place, so a failed or interrupted
import never leaves a partial entry, and a changed input can never hit a stale one.

An entry carries the SHA-256 of its content (header and arrays), checked on every read: an entry damaged on
disk is named in a warning, deleted and rebuilt from the motion file, instead of failing every later import.
Running out of disk space while storing one is a CacheError that names the cache folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ufo_core import formats
from ufo_core.atomic import atomic_output
from ufo_core.errors import NO_SPACE, FormatVersionError, UfoError
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import BodyTrajectory
from ufo_core.motion.validate import ClipReport
from ufo_core.motion.velocity import ClipVelocities
from ufo_core.robot.model import RobotModel


@dataclass(frozen=True)
class ImportedClip:
    """A clip at the control rate with its forward kinematics, its velocities (from the source rate,
    `ufo_core.motion.velocity`) and what validation measured on the original."""

    clip: MotionClip
    bodies: BodyTrajectory
    velocities: ClipVelocities
    report: ClipReport


_VELOCITIES = ("root_lin", "root_ang", "joint", "body_lin", "body_ang")


def default_cache_dir() -> Path:
    return Path(os.environ.get("UFO_CACHE_DIR", Path.home() / ".cache" / "ufo")) / "motion"


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def robot_fingerprint(robot: RobotModel) -> str:
    digest = hashlib.sha256(robot.spec.model_dump_json().encode())
    digest.update(robot.mjcf_path.read_bytes())
    return digest.hexdigest()


def cache_key(file_digest: str, reader: str, fps: float | None, robot_digest: str, control_hz: float) -> str:
    # The rate is tagged as a fallback: before, a given rate overrode the file's own, so entries keyed by the
    # bare rate may hold a clip at the wrong rate and must never be hit again.
    parts = [f"v{formats.FORMAT_VERSIONS['motion-cache']}", file_digest, reader, f"fallback-fps={fps!r}",
             robot_digest, repr(float(control_hz))]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


class CacheError(UfoError):
    """The cache cannot be written (a full disk, a read-only folder)."""


class DamagedCacheEntry(UserWarning):
    """A cache entry failed its check and was deleted; the file is imported again."""


def _content_digest(header: dict, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of an entry's header (without this digest) and of every array's name, dtype, shape and bytes."""
    digest = hashlib.sha256(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True).encode())
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.data)
    return digest.hexdigest()


class MotionCache:
    def __init__(self, root: Path | None = None):
        self.root = Path(root) if root is not None else default_cache_dir()

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    def load(self, key: str, source: Path) -> list[ImportedClip] | None:
        """The entry for `key`, with clip names and sources rebound to `source`: byte-identical files share
        an entry, but each keeps its own name (which train/test splits match on). None when there is no entry,
        or when the entry is damaged (it is then deleted, with a warning naming it, so the caller rebuilds it);
        an entry of another format version is a FormatVersionError, as for every file ufo writes."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            header = json.loads(bytes(arrays.pop("header")).decode())
            formats.check("motion-cache", header, path)
            if header.get("sha256") != _content_digest(header, arrays):
                raise ValueError("its content does not match its SHA-256")
            return [self._clip(arrays, i, meta, source) for i, meta in enumerate(header["clips"])]
        except FormatVersionError:
            raise
        except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
            warnings.warn(f"motion cache entry {path} is damaged ({type(exc).__name__}: {exc}); deleted, "
                          f"importing {source} again", DamagedCacheEntry, stacklevel=2)
            path.unlink(missing_ok=True)
            return None

    @staticmethod
    def _clip(arrays: dict[str, np.ndarray], i: int, meta: dict, source: Path) -> ImportedClip:
        clip = MotionClip(name=source.stem + meta["name_suffix"], source=str(source), fps=meta["fps"],
                          root_pos=arrays[f"{i}/root_pos"], root_quat=arrays[f"{i}/root_quat"],
                          joint_pos=arrays[f"{i}/joint_pos"], synthetic=meta["synthetic"])
        bodies = BodyTrajectory(pos=arrays[f"{i}/body_pos"], quat=arrays[f"{i}/body_quat"],
                                foot_z=arrays[f"{i}/foot_z"])
        velocities = ClipVelocities(**{k: arrays[f"{i}/vel_{k}"] for k in _VELOCITIES})
        return ImportedClip(clip=clip, bodies=bodies, velocities=velocities, report=ClipReport(**meta["report"]))

    def store(self, key: str, clips: list[ImportedClip], source: Path) -> Path:
        path = self.path(key)
        header = {**formats.stamp("motion-cache"),
                  "clips": [{"name_suffix": c.clip.name.removeprefix(source.stem), "fps": c.clip.fps,
                             "synthetic": c.clip.synthetic, "report": asdict(c.report)} for c in clips]}
        arrays: dict[str, np.ndarray] = {}
        for i, c in enumerate(clips):
            arrays.update({f"{i}/root_pos": c.clip.root_pos, f"{i}/root_quat": c.clip.root_quat,
                           f"{i}/joint_pos": c.clip.joint_pos,
                           f"{i}/body_pos": c.bodies.pos.astype(np.float32),  # float32: half the size
                           f"{i}/body_quat": c.bodies.quat.astype(np.float32),
                           f"{i}/foot_z": c.bodies.foot_z})
            arrays.update({f"{i}/vel_{k}": getattr(c.velocities, k) for k in _VELOCITIES})
        header["sha256"] = _content_digest(header, arrays)
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        try:
            with atomic_output(path) as tmp, tmp.open("wb") as fh:
                np.savez(fh, **arrays)
        except OSError as exc:
            if exc.errno not in NO_SPACE:
                raise
            raise CacheError(f"no space to write the motion cache entry {path} ({exc.strerror}): free space on "
                             f"that disk, or point UFO_CACHE_DIR at another (the cache is {self.root})") from None
        return path
