"""Download a robot's MJCF and meshes at a pinned commit into the user cache (`ufo robot fetch NAME`).

Manufacturers publish their robot descriptions in git repositories, not on a package index, under their own
licenses. So a robot plugin ships only a `RobotDownload`: the source repository, commit and license, and the
MJCF plus every mesh it references, each with size and SHA-256. `fetch_robot` gets exactly those files into
`<root>/<name>/` (root: `dest_root`, else `$UFO_ROBOT_DIR`, else `~/.cache/ufo/robots`), keeping the source
folder's layout so the MJCF finds its meshes, and records the provenance in `ufo-robot.json` there so that a
copied folder still says where it came from and under which license. `cached_mjcf` is the cheap check that
MJCF resolution uses: the MJCF path if every pinned file is there and intact, else None.

A mirror (`base_url`: http, https or file URL) is a copy of such a folder: it serves the files under the same
relative paths as the source does below `RobotDownload.base_url`.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from pydantic import Field, field_validator, model_validator

from ufo_core.config import StrictModel, atomic_write_text
from ufo_core.download import (
    SHA256_PATTERN,
    URL_SCHEMES,
    FetchError,
    PinnedSource,
    ProgressCallback,
    RemoteFile,
    check_relative_path,
    fetch_files,
    is_intact,
    join_url,
    repeated,
    scheme_ok,
)

ROBOT_DIR_ENV = "UFO_ROBOT_DIR"
DEFAULT_ROBOT_DIR = Path("~/.cache/ufo/robots")
METADATA_NAME = "ufo-robot.json"
#: Robot names become folder names; the same rule as RobotSpec.name.
ROBOT_NAME_PATTERN = r"^[a-z0-9][a-z0-9_\-]*$"


class RobotFile(StrictModel):
    """One file of a robot model, by its path relative to the model folder (and to the download's base URL)."""

    path: str
    bytes: int = Field(gt=0)
    sha256: str = Field(pattern=SHA256_PATTERN)

    @field_validator("path")
    @classmethod
    def _relative_inside(cls, path: str) -> str:
        check_relative_path(path, "robot folder")
        if path == METADATA_NAME:
            raise ValueError(f"'{METADATA_NAME}' is reserved for the download metadata")
        return path


class RobotDownload(PinnedSource):
    """Where a robot's model files come from (repository, commit, license, raw base URL) and what they are."""

    mjcf: str
    files: list[RobotFile] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent_files(self) -> RobotDownload:
        paths = [f.path for f in self.files]
        duplicates = repeated(paths)
        if duplicates:
            raise ValueError(f"duplicate file path(s): {', '.join(duplicates)}")
        if self.mjcf not in paths:
            raise ValueError(f"mjcf '{self.mjcf}' is not one of the files")
        return self

    @property
    def total_bytes(self) -> int:
        return sum(f.bytes for f in self.files)


def robot_dir(name: str, dest_root: Path | None = None) -> Path:
    """Folder of a robot's fetched model: `<dest_root or $UFO_ROBOT_DIR or ~/.cache/ufo/robots>/<name>`."""
    if not re.fullmatch(ROBOT_NAME_PATTERN, name):
        raise FetchError(f"'{name}' is not a robot name (lower-case letters, digits, '-' and '_')")
    root = dest_root or Path(os.environ.get(ROBOT_DIR_ENV) or DEFAULT_ROBOT_DIR)
    return Path(root).expanduser() / name


def fetch_robot(
    name: str,
    download: RobotDownload,
    dest_root: Path | None = None,
    base_url: str | None = None,
    *,
    timeout: float = 30,
    progress: ProgressCallback | None = None,
) -> Path:
    """Download the model files of robot `name` that are not already present and intact; returns the MJCF path.

    `base_url` replaces `download.base_url` with a mirror. Files already present and intact are not
    downloaded again; a file that fails verification is discarded, never left under its real name.
    """
    directory = robot_dir(name, dest_root)
    source = download.base_url if base_url is None else base_url
    if not scheme_ok(source):
        raise FetchError(f"mirror '{source}': URL scheme must be one of {', '.join(URL_SCHEMES)}")
    remote = [RemoteFile(dest=f.path, url=join_url(source, f.path), bytes=f.bytes, sha256=f.sha256)
              for f in download.files]
    alternative = (f"from a checkout of {download.repo} at commit {download.commit}, run\n"
                   f"  ufo robot fetch {name} --mirror file:///PATH/TO/{mirror_folder(download)}\n"
                   f"(the folder that holds {download.mjcf}, not the repository's root)")
    fetch_files(remote, directory, base_url=source, alternative=alternative, timeout=timeout, progress=progress)
    _write_metadata(name, download, directory)
    return directory / download.mjcf


def mirror_folder(download: RobotDownload) -> str:
    """The folder of a checkout that `--mirror` must name: the repository's name and the path below the
    commit in a raw URL (`booster_assets/robots/K1`), or the repository's name where the URL has no
    commit."""
    below = download.base_url.partition(f"/{download.commit}/")[2]
    return f"{download.repo.rsplit('/', 1)[-1]}/{below}".rstrip("/")


def cached_mjcf(name: str, download: RobotDownload, dest_root: Path | None = None) -> Path | None:
    """The fetched MJCF of robot `name` if every pinned file is in its folder and intact, else None."""
    directory = robot_dir(name, dest_root)
    if all(is_intact(directory / f.path, f.bytes, f.sha256) for f in download.files):
        return directory / download.mjcf
    return None


def _write_metadata(name: str, download: RobotDownload, directory: Path) -> None:
    record = {"robot": name, **download.model_dump(mode="json")}
    atomic_write_text(directory / METADATA_NAME, json.dumps(record, indent=2) + "\n")
