"""Download public motion datasets listed in a pinned catalog, verified by SHA-256 (`ufo data fetch`).

The catalog (`catalog/datasets.json`) names, for every dataset, the source repository and commit, the
license, and each file's source path, local name, size and SHA-256. Only those facts ship with ufo, never
the data: several datasets are licensed non-commercial / no-derivatives, so users fetch them from the
original source themselves and ufo merely checks that what arrived is exactly the pinned file.

Files land in `<root>/<dataset>/` where root is `dest_root`, else `$UFO_DATA_DIR`, else
`~/.cache/ufo/datasets`. The transfer itself is `ufo_core.download`'s: every file is streamed to a temporary
file next to its destination, checked, and renamed into place, so an interrupted or corrupted download never
leaves a file under its real name and a re-run only downloads what is missing. A mirror (`base_url` or
`$UFO_DATASET_MIRROR`: http, https or file URL) serves the files under their local names, i.e. it is a copy
of a fetched dataset folder; a `{name}` in the mirror URL is replaced by the dataset name so one mirror can
serve every dataset.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from pydantic import Field, field_validator, model_validator

from ufo_core.config import StrictModel, atomic_write_text
from ufo_core.download import (
    SHA1_PATTERN,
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

# The errors of the shared downloader are part of this module's API (`ufo_core.motion.datasets.OfflineError`).
from ufo_core.download import ChecksumMismatchError as ChecksumMismatchError
from ufo_core.download import DownloadError as DownloadError
from ufo_core.download import OfflineError as OfflineError

CATALOG_PATH = Path(__file__).parent / "catalog" / "datasets.json"
METADATA_NAME = "ufo-dataset.json"
METADATA_VERSION = 1
DATA_DIR_ENV = "UFO_DATA_DIR"
MIRROR_ENV = "UFO_DATASET_MIRROR"
DEFAULT_DATA_DIR = Path("~/.cache/ufo/datasets")
#: What an offline error suggests besides downloading the listed files by hand.
_OFFLINE_ALTERNATIVE = "copy an existing dataset folder there"

#: Dataset errors and the shared downloader's errors are one family, so catching DatasetError still catches
#: a checksum mismatch, a failed download or an offline host.
DatasetError = FetchError


class UnknownDatasetError(DatasetError):
    """The name is not in the catalog; the message lists the names that are."""

    def __init__(self, name: str, known: list[str]):
        self.name = name
        self.known = known
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        super().__init__(f"unknown dataset '{name}'{hint}; known datasets: {', '.join(known)}")


class DatasetFile(StrictModel):
    """One file of a dataset: where it is in the source, where it goes locally, and what it must hash to."""

    source: str = Field(min_length=1)
    dest: str
    bytes: int = Field(gt=0)
    sha256: str = Field(pattern=SHA256_PATTERN)
    git_blob_sha1: str | None = Field(default=None, pattern=SHA1_PATTERN)
    format: str | None = None
    fps: float | None = Field(default=None, gt=0)

    @field_validator("dest")
    @classmethod
    def _relative_inside(cls, dest: str) -> str:
        check_relative_path(dest, "dataset folder")
        if dest == METADATA_NAME:
            raise ValueError(f"'{METADATA_NAME}' is reserved for the dataset metadata")
        return dest


class Dataset(PinnedSource):
    """A catalog entry: provenance, license and the pinned files of one dataset."""

    name: str = Field(pattern=r"^[a-z0-9][a-z0-9._-]*$")
    robot: str
    description: str
    license_note: str
    format: str
    fps: float = Field(gt=0)
    files: list[DatasetFile] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique_dests(self) -> Dataset:
        duplicates = repeated([f.dest for f in self.files])
        if duplicates:
            raise ValueError(f"duplicate file dest(s): {', '.join(duplicates)}")
        return self

    @property
    def total_bytes(self) -> int:
        return sum(f.bytes for f in self.files)


class Catalog(StrictModel):
    """All datasets ufo knows how to fetch; `catalog_version` is recorded in every fetched folder."""

    catalog_version: int = Field(ge=1)
    datasets: list[Dataset]

    @model_validator(mode="after")
    def _unique_names(self) -> Catalog:
        names = [d.name for d in self.datasets]
        if len(set(names)) != len(names):
            raise ValueError("dataset names must be unique")
        return self

    def get(self, name: str) -> Dataset:
        for dataset in self.datasets:
            if dataset.name == name:
                return dataset
        raise UnknownDatasetError(name, [d.name for d in self.datasets])


class MetadataFile(StrictModel):
    dest: str
    bytes: int
    sha256: str


class DatasetMetadata(StrictModel):
    """`ufo-dataset.json`: what a folder holds, so a copied folder documents its own license and origin."""

    metadata_version: int
    dataset: str
    catalog_version: int
    license: str
    license_note: str
    repo: str
    commit: str
    complete: bool
    files: list[MetadataFile]


@dataclass(frozen=True)
class FetchResult:
    """What a fetch did: files downloaded now, files already present and verified, and where they are."""

    dataset: str
    directory: Path
    downloaded: list[str]
    skipped: list[str]
    bytes_downloaded: int
    metadata_path: Path
    complete: bool


@dataclass(frozen=True)
class VerifyReport:
    """Result of re-hashing a dataset folder against the catalog."""

    dataset: str
    directory: Path
    ok: list[str]
    missing: list[str]
    corrupt: list[str]

    @property
    def complete(self) -> bool:
        return not self.missing and not self.corrupt


def load_catalog(path: Path | None = None) -> Catalog:
    """The catalog shipped with ufo, or another one (a test's, a site's own) at `path`."""
    return Catalog.load(path or CATALOG_PATH)


def list_datasets(catalog: Catalog | None = None) -> list[Dataset]:
    """Catalog entries in catalog order, for `ufo data fetch --list`."""
    return list((catalog or load_catalog()).datasets)


def dataset_dir(name: str, dest_root: Path | None = None) -> Path:
    """Folder of a dataset: `<dest_root or $UFO_DATA_DIR or ~/.cache/ufo/datasets>/<name>`."""
    root = dest_root or Path(os.environ.get(DATA_DIR_ENV) or DEFAULT_DATA_DIR)
    return Path(root).expanduser() / name


def fetch_dataset(
    name: str,
    dest_root: Path | None = None,
    *,
    base_url: str | None = None,
    timeout: float = 30,
    progress: ProgressCallback | None = None,
    only: list[str] | None = None,
    catalog: Catalog | None = None,
) -> FetchResult:
    """Download the files of dataset `name` that are not already present and intact, verifying each one.

    `base_url` (else `$UFO_DATASET_MIRROR`) fetches from a mirror laid out like a dataset folder instead of
    the source repository. `only` restricts the fetch to some files (by their local name). `catalog`
    replaces the shipped catalog, e.g. with a test's own entries. The metadata file is written once every
    selected file is verified; it lists every catalog file present and intact, not just this call's.
    """
    catalog = catalog or load_catalog()
    dataset = catalog.get(name)
    selected = _select(dataset, only)
    directory = dataset_dir(dataset.name, dest_root)
    mirror = base_url or os.environ.get(MIRROR_ENV) or None
    if mirror is not None and not scheme_ok(mirror):
        raise DatasetError(f"mirror '{mirror}': URL scheme must be one of {', '.join(URL_SCHEMES)}")

    remote = [RemoteFile(dest=f.dest, url=_file_url(dataset, f, mirror), bytes=f.bytes, sha256=f.sha256)
              for f in selected]
    outcome = fetch_files(remote, directory, base_url=_url_base(dataset, mirror), alternative=_OFFLINE_ALTERNATIVE,
                          timeout=timeout, progress=progress)

    selected_dests = {f.dest for f in selected}
    present = [f for f in dataset.files if f.dest in selected_dests or _is_intact(directory / f.dest, f)]
    metadata_path = _write_metadata(dataset, catalog.catalog_version, directory, present)
    return FetchResult(
        dataset=dataset.name,
        directory=directory,
        downloaded=outcome.downloaded,
        skipped=outcome.skipped,
        bytes_downloaded=outcome.bytes_downloaded,
        metadata_path=metadata_path,
        complete=len(present) == len(dataset.files),
    )


def verify_dataset(
    name: str, dest_root: Path | None = None, *, catalog: Catalog | None = None
) -> VerifyReport:
    """Re-hash every file of a fetched (or copied) dataset folder against the catalog."""
    dataset = (catalog or load_catalog()).get(name)
    directory = dataset_dir(dataset.name, dest_root)
    ok: list[str] = []
    missing: list[str] = []
    corrupt: list[str] = []
    for file in dataset.files:
        path = directory / file.dest
        if not path.is_file():
            missing.append(file.dest)
        elif _is_intact(path, file):
            ok.append(file.dest)
        else:
            corrupt.append(file.dest)
    return VerifyReport(dataset=dataset.name, directory=directory, ok=ok, missing=missing, corrupt=corrupt)


def _select(dataset: Dataset, only: Iterable[str] | None) -> list[DatasetFile]:
    if only is None:
        return list(dataset.files)
    wanted = set(only)
    unknown = sorted(wanted - {f.dest for f in dataset.files})
    if unknown:
        raise DatasetError(
            f"dataset '{dataset.name}' has no file(s) {', '.join(unknown)}; "
            f"its files are named like {dataset.files[0].dest}"
        )
    return [f for f in dataset.files if f.dest in wanted]


def _url_base(dataset: Dataset, mirror: str | None) -> str:
    """The source repository's raw URL prefix, or the mirror's folder for this dataset."""
    if mirror is None:
        return dataset.base_url
    return mirror.replace("{name}", dataset.name).rstrip("/") + "/"


def _file_url(dataset: Dataset, file: DatasetFile, mirror: str | None) -> str:
    # The source keeps its own layout; a mirror is a copy of a dataset folder, so it uses local names.
    return join_url(_url_base(dataset, mirror), file.source if mirror is None else file.dest)


def _is_intact(path: Path, file: DatasetFile) -> bool:
    return is_intact(path, file.bytes, file.sha256)


def _write_metadata(
    dataset: Dataset, catalog_version: int, directory: Path, present: list[DatasetFile]
) -> Path:
    metadata = DatasetMetadata(
        metadata_version=METADATA_VERSION,
        dataset=dataset.name,
        catalog_version=catalog_version,
        license=dataset.license,
        license_note=dataset.license_note,
        repo=dataset.repo,
        commit=dataset.commit,
        complete=len(present) == len(dataset.files),
        files=[MetadataFile(dest=f.dest, bytes=f.bytes, sha256=f.sha256) for f in present],
    )
    path = directory / METADATA_NAME
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, metadata.model_dump_json(indent=2) + "\n")
    return path
