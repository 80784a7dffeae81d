"""Data manifest: which motion sources a run uses, their fixed mixture weights and train/test splits, and
(after `ufo data import`) the resolved clips with their content hashes.

Paths are relative to the manifest's own folder, so a manifest and its data can move together.
"""

from __future__ import annotations

import fnmatch
import glob
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, PrivateAttr, model_validator

from ufo_core import formats, strict_yaml
from ufo_core.config import StrictModel, atomic_write_text
from ufo_core.errors import ConfigError
from ufo_core.motion.files import motion_files_in, motion_suffixes
from ufo_core.motion.validate import MAX_FPS, MIN_FPS

#: Mixture weights are relative; the cap keeps their sum finite (1e308 + 1e308 is inf, and inf / inf NaN).
MAX_WEIGHT = 1e6
#: What to do with a motion file (or anything else) given where a manifest belongs (`--data`, `--manifest`).
_NOT_A_MANIFEST = ("{path} is not a manifest: to train or evaluate on motion files, import them first, "
                   "e.g. `ufo data import mine={path} --robot g1 --fps 30 --out manifest.yaml` (--fps for files "
                   "that state no rate), then pass manifest.yaml")


class DatasetEntry(StrictModel):
    """One source: files, folders or glob patterns of one format, at one mixture weight.

    `split: test` holds a whole source out of training (e.g. g1_moves held out from LAFAN1 training);
    `test_clips` holds out the clips whose names match any of these patterns. `fps` is the rate of the files
    that state none; a file that states its own must agree with it.
    """

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    paths: list[str] = Field(min_length=1)
    format: str = "auto"
    fps: float | None = Field(default=None, ge=MIN_FPS, le=MAX_FPS, allow_inf_nan=False)
    weight: float = Field(default=1.0, ge=0, le=MAX_WEIGHT, allow_inf_nan=False)
    split: Literal["train", "test"] = "train"
    test_clips: list[str] = []

    def split_of(self, clip_name: str) -> str:
        if self.split == "test" or any(fnmatch.fnmatch(clip_name, p) for p in self.test_clips):
            return "test"
        return "train"

    def files(self, base: Path, source: Path | None = None) -> list[Path]:
        """Every file the entry names, sorted; folders are searched recursively for motion files.

        A path that names nothing is an error, a folder without motion files too: a source that silently
        contributed no clips would hand its share of the mixture to the others. `source` is the manifest
        file, named in the error.
        """
        found: list[Path] = []
        for pattern in self.paths:
            full = Path(pattern).expanduser()
            full = full if full.is_absolute() else base / full
            if full.is_dir():
                inside = motion_files_in(full)
                if not inside:
                    raise ConfigError(f"dataset '{self.name}': folder {full} holds no motion files (looked for "
                                      f"{', '.join(motion_suffixes())}, in subfolders too); add its motion files, "
                                      "or remove the folder from the dataset (or the dataset)",
                                      field=f"datasets.{self.name}.paths", source=source)
                found.extend(inside)
            else:
                matches = sorted(Path(p) for p in glob.glob(str(full)))
                if not matches:
                    raise ConfigError(f"dataset '{self.name}': '{pattern}' matches no file (looked in "
                                      f"{full.parent}); paths are relative to the manifest's folder",
                                      field=f"datasets.{self.name}.paths", source=source)
                found.extend(matches)
        return found


class ClipRecord(StrictModel):
    """A resolved clip, as written by `ufo data import`."""

    dataset: str
    name: str
    file: str
    sha256: str
    cache_key: str
    frames: int = Field(ge=0)
    seconds: float = Field(ge=0, allow_inf_nan=False)
    split: Literal["train", "test"]
    limit_violation_pct: float = Field(ge=0, le=100, allow_inf_nan=False)
    lowest_foot_z_median: float = Field(allow_inf_nan=False)


class Manifest(StrictModel):
    """Datasets of one robot at one control rate. `source` is the file it was read from (None when built in
    memory), so that errors found later, when its clips are imported, can name it."""

    format: Literal["manifest"] = "manifest"
    format_version: int = formats.FORMAT_VERSIONS["manifest"]
    ufo_version: str = ""
    robot: str
    # a rate the motion checks accept: `.inf` or 1e6 used to end in OverflowError / MemoryError when resampling
    control_hz: float = Field(default=50.0, ge=MIN_FPS, le=MAX_FPS, allow_inf_nan=False)
    datasets: list[DatasetEntry] = Field(min_length=1)
    clips: list[ClipRecord] = []
    _source: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _check(self) -> Manifest:
        names = [d.name for d in self.datasets]
        if len(set(names)) != len(names):
            raise ValueError(f"dataset names must be unique: {names}")
        if not any(d.split == "train" and d.weight > 0 for d in self.datasets):
            raise ValueError("no training dataset with a positive weight: give at least one dataset "
                             "`split: train` (the default) and a weight > 0")
        return self

    def __eq__(self, other: object) -> bool:
        """Manifests with the same content are equal, wherever each was read from."""
        if not isinstance(other, Manifest):
            return NotImplemented
        return self.model_dump() == other.model_dump()

    @property
    def source(self) -> Path | None:
        return self._source

    @classmethod
    def from_data(cls, data: Any, *, source: str | Path | None = None) -> Manifest:
        manifest = super().from_data(data, source=source)
        manifest._source = Path(source) if source is not None else None
        return manifest

    @classmethod
    def read(cls, path: str | Path) -> tuple[Manifest, Path]:
        """Load and version-check; returns the manifest and the folder its paths are relative to."""
        path = Path(path)
        if path.name.lower().endswith(motion_suffixes()):
            raise ConfigError(_NOT_A_MANIFEST.format(path=path), source=path)
        try:
            data = strict_yaml.load(path.read_text(), path)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise ConfigError(f"cannot read manifest: {exc}", source=path) from None
        if not isinstance(data, dict):
            raise ConfigError(f"a manifest is a YAML mapping of datasets; {_NOT_A_MANIFEST.format(path=path)}",
                              source=path)
        data.setdefault("format", "manifest")
        data.setdefault("format_version", formats.FORMAT_VERSIONS["manifest"])
        formats.check("manifest", data, path)
        return cls.from_data(data, source=path), path.parent.resolve()

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        data = {**self.model_dump(mode="json"), **formats.stamp("manifest")}
        atomic_write_text(path, yaml.safe_dump(data, sort_keys=False))
        return path

    def train_weights(self) -> dict[str, float]:
        """Normalised weights of the training datasets."""
        train = {d.name: d.weight for d in self.datasets if d.split == "train"}
        total = sum(train.values())
        return {k: v / total for k, v in train.items()}
