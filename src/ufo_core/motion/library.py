"""The motion library: a manifest's clips imported for one robot at the control rate, with forward
kinematics, velocities, dataset membership and split; the source of reset states and expert batches, which
are drawn per 10 s window of the clips (`ufo_core.motion.windows`).

Import pipeline per file: read (MotionSource) → validate and reorder joints → velocities at the source rate →
resample to the control rate → forward kinematics → content-addressed cache. Files already in the cache are
loaded, not recomputed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ufo_core import __version__
from ufo_core.errors import ConfigError
from ufo_core.motion.cache import (
    ImportedClip,
    MotionCache,
    cache_key,
    file_sha256,
    robot_fingerprint,
)
from ufo_core.motion.clip import MotionClip
from ufo_core.motion.kinematics import BodyTrajectory, forward_kinematics
from ufo_core.motion.manifest import ClipRecord, DatasetEntry, Manifest
from ufo_core.motion.resample import resample
from ufo_core.motion.validate import ClipReport, conform, measure
from ufo_core.motion.velocity import resample_velocities, source_velocities
from ufo_core.motion.windows import Windows, clip_windows
from ufo_core.registry import get_registry
from ufo_core.robot.model import RobotModel

SYNTHETIC_DATASET = "synthetic"


@dataclass(frozen=True)
class LibraryClip:
    dataset: str
    split: str
    file: str
    sha256: str
    cache_key: str
    data: ImportedClip

    @property
    def clip(self) -> MotionClip:
        return self.data.clip

    def record(self) -> ClipRecord:
        return ClipRecord(dataset=self.dataset, name=self.clip.name, file=self.file, sha256=self.sha256,
                          cache_key=self.cache_key, frames=self.clip.num_frames, seconds=round(self.clip.duration, 4),
                          split=self.split, limit_violation_pct=round(self.data.report.limit_violation_pct, 4),
                          lowest_foot_z_median=round(float(np.median(self.data.bodies.lowest_foot_z)), 5))


def import_clip(clip: MotionClip, report: ClipReport, robot: RobotModel, control_hz: float) -> ImportedClip:
    """Resample a validated clip to the control rate and add its forward kinematics and velocities. The
    velocities are differentiated (and the body ones smoothed) at the clip's own rate, then resampled
    (`ufo_core.motion.velocity`). Body poses and velocities are derived data for observations and are kept in
    float32, as in the cache, so a cold and a warm import agree."""
    at_rate = resample(clip, control_hz)
    fk = forward_kinematics(robot, at_rate)
    source_fk = fk if at_rate is clip else forward_kinematics(robot, clip)
    vel = resample_velocities(source_velocities(clip, source_fk), clip.fps, control_hz)
    velocities = replace(vel, body_lin=vel.body_lin.astype(np.float32), body_ang=vel.body_ang.astype(np.float32))
    bodies = BodyTrajectory(pos=fk.pos.astype(np.float32), quat=fk.quat.astype(np.float32), foot_z=fk.foot_z)
    return ImportedClip(clip=at_rate, bodies=bodies, velocities=velocities, report=report)


def import_file(path: Path, robot: RobotModel, *, source, fps: float | None, control_hz: float,
                cache: MotionCache | None) -> tuple[str, str, list[ImportedClip]]:
    """(file sha256, cache key, clips) for one file; read from the cache when possible, stored after.

    Nothing is written unless every clip of the file validated, so bad input leaves no cache entry.
    """
    digest = file_sha256(path)
    key = cache_key(digest, source.name, fps, robot_fingerprint(robot), control_hz)
    if cache is not None and (cached := cache.load(key, path)) is not None:
        return digest, key, cached
    imported = [import_clip(*conform(raw, robot), robot, control_hz)
                for raw in source.read(path, robot.spec, fps=fps)]
    if cache is not None:
        cache.store(key, imported, path)
    return digest, key, imported


class MotionLibrary:
    def __init__(self, robot: RobotModel, control_hz: float, clips: list[LibraryClip],
                 weights: dict[str, float]):
        self.robot = robot
        self.control_hz = control_hz
        self.clips = clips
        self.weights = weights  # normalised, training datasets only

    @classmethod
    def from_manifest(cls, manifest: Manifest, base: Path, robot: RobotModel, *, cache: MotionCache | None = None,
                      on_file: Callable[[Path], None] | None = None) -> MotionLibrary:
        registry = get_registry()
        files = [(entry, path) for entry in manifest.datasets for path in entry.files(base, manifest.source)]
        clips: list[LibraryClip] = []
        for entry, path in files:
            source = registry.motion_source_for(path, entry.format)
            digest, key, imported = import_file(path, robot, source=source, fps=entry.fps,
                                                control_hz=manifest.control_hz, cache=cache)
            clips.extend(_library_clip(entry, path, digest, key, c) for c in imported)
            if on_file:
                on_file(path)
        _check_training_clips(manifest, clips)
        return cls(robot, manifest.control_hz, clips, manifest.train_weights())

    @classmethod
    def synthetic(cls, robot: RobotModel, control_hz: float = 50.0) -> MotionLibrary:
        """The embedded default: kinematic clips synthesised for this robot (no data needed)."""
        from ufo_core.motion.synth import synthesize_default_motions
        clips = []
        for clip in synthesize_default_motions(robot, fps=control_hz):
            data = import_clip(clip, measure(clip, robot), robot, control_hz)
            clips.append(LibraryClip(dataset=SYNTHETIC_DATASET, split="train", file="<synthesized>", sha256="",
                                     cache_key="", data=data))
        return cls(robot, control_hz, clips, {SYNTHETIC_DATASET: 1.0})

    def manifest(self, datasets: list[DatasetEntry]) -> Manifest:
        return Manifest(ufo_version=__version__, robot=self.robot.spec.name, control_hz=self.control_hz,
                        datasets=datasets, clips=[c.record() for c in self.clips])

    def split(self, name: str) -> list[LibraryClip]:
        return [c for c in self.clips if c.split == name]

    def train_sampler(self, *, seed: int, sampler: str = "fixed-ratio"):
        """A Sampler over the 10 s windows of the training clips with the manifest's dataset ratio; its ids
        index `windows(split("train"))`."""
        return self.sampler_over(self.split("train"), seed=seed, weights=self.weights, sampler=sampler)

    @staticmethod
    def windows(clips: list[LibraryClip]) -> Windows:
        """The 10 s windows of `clips` (`ufo_core.motion.windows`): the units a sampler over them draws."""
        return clip_windows(clips)

    def sampler_over(self, clips: list[LibraryClip], *, seed: int, weights: dict[str, float] | None = None,
                     sampler: str = "fixed-ratio"):
        """A Sampler over the 10 s windows of `clips` (ids index `windows(clips)`, each window in its clip's
        dataset), so that a clip weighs by its number of windows, as in the reference, whose motions were
        windows; datasets weigh `weights`, equally when None. `sampler`: a registered sampler's name."""
        names = list(weights) if weights is not None else sorted({c.dataset for c in clips})
        share = [weights[n] for n in names] if weights is not None else [1.0] * len(names)
        window_dataset = [names.index(clips[c].dataset) for c in self.windows(clips).clip]
        return get_registry().sampler(sampler)(window_dataset, share, seed=seed)


def _check_training_clips(manifest: Manifest, clips: list[LibraryClip]) -> None:
    """Every training dataset with a weight must keep a training clip: otherwise the sampler would hand its
    share to the other datasets (or have nothing to draw), and the fixed ratio the manifest asks for would
    silently not hold."""
    for entry in manifest.datasets:
        if entry.split != "train" or entry.weight <= 0:
            continue
        own = [c for c in clips if c.dataset == entry.name]
        if not own:
            raise ConfigError(f"dataset '{entry.name}' has weight {entry.weight:g} but its files hold no clips; "
                              "give it motion files, or remove it", field=f"datasets.{entry.name}.paths",
                              source=manifest.source)
        if not any(c.split == "train" for c in own):
            raise ConfigError(f"dataset '{entry.name}' has weight {entry.weight:g} but no training clip: its "
                              f"test_clips {entry.test_clips} hold out all {len(own)} of its clips. Narrow "
                              "test_clips, or set `split: test` to hold the whole dataset out (its weight then "
                              "does not count)", field=f"datasets.{entry.name}.test_clips", source=manifest.source)


def _library_clip(entry: DatasetEntry, path: Path, digest: str, key: str, data: ImportedClip) -> LibraryClip:
    return LibraryClip(dataset=entry.name, split=entry.split_of(data.clip.name), file=str(path), sha256=digest,
                       cache_key=key, data=data)
