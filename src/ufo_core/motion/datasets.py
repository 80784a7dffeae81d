"""Download public motion datasets listed in a pinned catalog, verified by SHA-256 (`ufo data fetch`).

The catalog (`catalog/datasets.json`) names, for every dataset, the source repository and commit, the
license, and each file's source path, local name, size and SHA-256. Only those facts ship with ufo, never
the data: several datasets are licensed non-commercial / no-derivatives, so users fetch them from the
original source themselves and ufo merely checks that what arrived is exactly the pinned file.

Files land in `<root>/<dataset>/` where root is `dest_root`, else `$UFO_DATA_DIR`, else
`~/.cache/ufo/datasets`. Every file is streamed to a temporary file next to its destination, checked, and
renamed into place, so an interrupted or corrupted download never leaves a file under its real name and a
re-run only downloads what is missing. A mirror (`base_url` or `$UFO_DATASET_MIRROR`: http, https or file
URL) serves the files under their local names, i.e. it is a copy of a fetched dataset folder; a `{name}`
in the mirror URL is replaced by the dataset name so one mirror can serve every dataset.
"""

from __future__ import annotations

import difflib
import hashlib
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from http.client import HTTPException
from pathlib import Path, PurePosixPath
from typing import BinaryIO
from urllib.error import HTTPError, URLError
from urllib.parse import quote, urlparse
from urllib.request import Request, urlopen

from pydantic import Field, field_validator, model_validator

from ufo_core.config import StrictModel, atomic_write_text
from ufo_core.errors import UfoError

CATALOG_PATH = Path(__file__).parent / "catalog" / "datasets.json"
METADATA_NAME = "ufo-dataset.json"
METADATA_VERSION = 1
DATA_DIR_ENV = "UFO_DATA_DIR"
MIRROR_ENV = "UFO_DATASET_MIRROR"
DEFAULT_DATA_DIR = Path("~/.cache/ufo/datasets")
URL_SCHEMES = ("http", "https", "file")

_CHUNK = 1 << 16
_SHA256 = r"^[0-9a-f]{64}$"
_SHA1 = r"^[0-9a-f]{40}$"
#: How many missing files an offline error spells out before summarising the rest.
_MISSING_SHOWN = 5

#: Called as progress(bytes_done, bytes_total) for the files this fetch downloads.
ProgressCallback = Callable[[int, int], None]


class DatasetError(UfoError):
    """A dataset cannot be fetched or checked."""


class UnknownDatasetError(DatasetError):
    """The name is not in the catalog; the message lists the names that are."""

    def __init__(self, name: str, known: list[str]):
        self.name = name
        self.known = known
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        super().__init__(f"unknown dataset '{name}'{hint}; known datasets: {', '.join(known)}")


class ChecksumMismatchError(DatasetError):
    """A downloaded file is not the pinned one (corrupted transfer, changed mirror or wrong catalog)."""

    def __init__(
        self,
        file: str,
        url: str,
        *,
        expected_sha256: str,
        actual_sha256: str,
        expected_bytes: int,
        actual_bytes: int,
    ):
        self.file = file
        self.url = url
        self.expected_sha256 = expected_sha256
        self.actual_sha256 = actual_sha256
        self.expected_bytes = expected_bytes
        self.actual_bytes = actual_bytes
        super().__init__(
            f"{file}: checksum mismatch for {url}: "
            f"expected sha256 {expected_sha256} ({expected_bytes} bytes), "
            f"got sha256 {actual_sha256} ({actual_bytes} bytes); the download was discarded"
        )


class DownloadError(DatasetError):
    """The source answered but did not deliver a file (HTTP error, missing file on a file:// mirror)."""

    def __init__(self, file: str, url: str, reason: str):
        self.file = file
        self.url = url
        super().__init__(f"{file}: cannot download {url}: {reason}")


class OfflineError(DatasetError):
    """The host could not be reached at all; the message says how to get the missing files by hand."""

    def __init__(
        self, host: str, reason: str, directory: Path, missing: list[tuple[str, str]], base_url: str
    ):
        self.host = host
        self.directory = directory
        self.missing = [dest for dest, _ in missing]
        shown = "\n".join(f"  {dest} from {url}" for dest, url in missing[:_MISSING_SHOWN])
        more = len(missing) - _MISSING_SHOWN
        rest = f"\n  and {more} more from {base_url}" if more > 0 else ""
        super().__init__(
            f"cannot reach {host} ({reason}); you appear to be offline. Download the files manually from the "
            f"URLs below and place them in {directory}, or copy an existing dataset folder there. "
            f"Still missing {len(missing)} file(s):\n{shown}{rest}"
        )


class DatasetFile(StrictModel):
    """One file of a dataset: where it is in the source, where it goes locally, and what it must hash to."""

    source: str = Field(min_length=1)
    dest: str
    bytes: int = Field(gt=0)
    sha256: str = Field(pattern=_SHA256)
    git_blob_sha1: str | None = Field(default=None, pattern=_SHA1)
    format: str | None = None
    fps: float | None = Field(default=None, gt=0)

    @field_validator("dest")
    @classmethod
    def _relative_inside(cls, dest: str) -> str:
        # A catalog or mirror must never be able to write outside the dataset folder.
        parts = PurePosixPath(dest).parts
        if not parts or dest.startswith("/") or "\\" in dest or any(p in (".", "..") for p in parts):
            raise ValueError(f"'{dest}' must be a relative POSIX path inside the dataset folder")
        if dest == METADATA_NAME:
            raise ValueError(f"'{METADATA_NAME}' is reserved for the dataset metadata")
        return dest


class Dataset(StrictModel):
    """A catalog entry: provenance, license and the pinned files of one dataset."""

    name: str = Field(pattern=r"^[a-z0-9][a-z0-9._-]*$")
    robot: str
    description: str
    license: str
    license_note: str
    repo: str
    commit: str = Field(pattern=_SHA1)
    base_url: str
    format: str
    fps: float = Field(gt=0)
    files: list[DatasetFile] = Field(min_length=1)

    @field_validator("base_url")
    @classmethod
    def _url_prefix(cls, url: str) -> str:
        if not _scheme_ok(url):
            raise ValueError(f"URL scheme must be one of {', '.join(URL_SCHEMES)}")
        if not url.endswith("/"):
            raise ValueError("must end with '/' (file source paths are appended to it)")
        return url

    @model_validator(mode="after")
    def _unique_dests(self) -> Dataset:
        dests = [f.dest for f in self.files]
        duplicates = sorted({d for d in dests if dests.count(d) > 1})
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


class _Unreachable(Exception):
    """The host did not answer; `fetch_dataset` adds the list of missing files and raises OfflineError."""

    def __init__(self, host: str, reason: str):
        super().__init__(host, reason)
        self.host = host
        self.reason = reason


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
    if mirror is not None and not _scheme_ok(mirror):
        raise DatasetError(f"mirror '{mirror}': URL scheme must be one of {', '.join(URL_SCHEMES)}")

    todo = [f for f in selected if not _is_intact(directory / f.dest, f)]
    todo_dests = {f.dest for f in todo}
    total = sum(f.bytes for f in todo)
    done = 0

    def advance(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total)

    if progress is not None:
        progress(0, total)
    for i, file in enumerate(todo):
        try:
            _download(_file_url(dataset, file, mirror), directory / file.dest, file, timeout, advance)
        except _Unreachable as exc:
            missing = [(f.dest, _file_url(dataset, f, mirror)) for f in todo[i:]]
            raise OfflineError(exc.host, exc.reason, directory, missing, _url_base(dataset, mirror)) from None

    selected_dests = {f.dest for f in selected}
    present = [f for f in dataset.files if f.dest in selected_dests or _is_intact(directory / f.dest, f)]
    metadata_path = _write_metadata(dataset, catalog.catalog_version, directory, present)
    return FetchResult(
        dataset=dataset.name,
        directory=directory,
        downloaded=[f.dest for f in todo],
        skipped=[f.dest for f in selected if f.dest not in todo_dests],
        bytes_downloaded=total,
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


def _scheme_ok(url: str) -> bool:
    return urlparse(url).scheme in URL_SCHEMES


def _url_base(dataset: Dataset, mirror: str | None) -> str:
    """The source repository's raw URL prefix, or the mirror's folder for this dataset."""
    if mirror is None:
        return dataset.base_url
    return mirror.replace("{name}", dataset.name).rstrip("/") + "/"


def _file_url(dataset: Dataset, file: DatasetFile, mirror: str | None) -> str:
    # The source keeps its own layout; a mirror is a copy of a dataset folder, so it uses local names.
    return _url_base(dataset, mirror) + quote(file.source if mirror is None else file.dest)


def _sha256_of(path: Path) -> str:
    with path.open("rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def _is_intact(path: Path, file: DatasetFile) -> bool:
    """True if the file has the pinned size and hash (size first: it is free and usually decides)."""
    return path.is_file() and path.stat().st_size == file.bytes and _sha256_of(path) == file.sha256


def _download(
    url: str, target: Path, file: DatasetFile, timeout: float, advance: Callable[[int], None]
) -> None:
    """Stream `url` to a temp file beside `target`, verify it, and rename it into place."""
    target.parent.mkdir(parents=True, exist_ok=True)
    # A stale copy that failed verification must not stay under the real name if this download fails too.
    target.unlink(missing_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as out:
            actual_sha256, actual_bytes = _stream(url, out, timeout, advance, file.dest)
            out.flush()
            os.fsync(out.fileno())
        if actual_bytes != file.bytes or actual_sha256 != file.sha256:
            raise ChecksumMismatchError(
                file.dest,
                url,
                expected_sha256=file.sha256,
                actual_sha256=actual_sha256,
                expected_bytes=file.bytes,
                actual_bytes=actual_bytes,
            )
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)


def _stream(
    url: str, out: BinaryIO, timeout: float, advance: Callable[[int], None], dest: str
) -> tuple[str, int]:
    """Copy the response body to `out`; returns its (sha256, size). Network failures become `_Unreachable`."""
    request = Request(url, headers={"User-Agent": "ufo-data-fetch"})
    try:
        response = urlopen(request, timeout=timeout)
    except HTTPError as exc:
        exc.close()
        raise DownloadError(dest, url, f"HTTP {exc.code} {exc.reason}") from None
    except URLError as exc:
        raise _failure(url, exc.reason, dest) from None
    except (OSError, HTTPException) as exc:
        raise _failure(url, exc, dest) from None
    digest = hashlib.sha256()
    size = 0
    with response:
        while True:
            try:
                chunk = response.read(_CHUNK)
            except (OSError, HTTPException) as exc:
                raise _failure(url, exc, dest) from None
            if not chunk:
                break
            out.write(chunk)
            digest.update(chunk)
            size += len(chunk)
            advance(len(chunk))
    return digest.hexdigest(), size


def _failure(url: str, reason: object, dest: str) -> Exception:
    """A file:// source that fails is a missing file; an http(s) one that fails means no network."""
    text = getattr(reason, "strerror", None) or str(reason) or type(reason).__name__
    parsed = urlparse(url)
    if parsed.scheme == "file":
        return DownloadError(dest, url, text)
    return _Unreachable(parsed.netloc, text)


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
