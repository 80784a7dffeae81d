"""Fetch pinned files over http(s) or from a file:// mirror, verified by size and SHA-256.

Shared by `ufo data fetch` (motion datasets) and `ufo robot fetch` (robot models). ufo ships only the facts
about third-party files (where they are, how large, what they hash to), never the files themselves: they
carry their own licenses, so users get them from the source and ufo merely checks that exactly the pinned
bytes arrived.

Every file is streamed to a temporary file next to its destination, checked, and renamed into place, so an
interrupted or corrupted download never leaves a file under its real name, and a re-run only downloads what
is missing or damaged. A host that does not answer at all raises `OfflineError`, which names the host, the
files still missing with their URLs, and how to get them by hand; a file:// mirror that lacks a file is a
`DownloadError` instead, since no network is involved.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from http.client import HTTPException
from pathlib import Path, PurePosixPath
from typing import BinaryIO
from urllib.error import HTTPError, URLError
from urllib.parse import quote, urlparse
from urllib.request import Request, urlopen

from pydantic import Field, field_validator

from ufo_core.config import StrictModel
from ufo_core.errors import UfoError

URL_SCHEMES = ("http", "https", "file")
#: Field patterns for pinned hashes and commits.
SHA256_PATTERN = r"^[0-9a-f]{64}$"
SHA1_PATTERN = r"^[0-9a-f]{40}$"

_CHUNK = 1 << 16
#: How many missing files an offline error spells out before summarising the rest.
_MISSING_SHOWN = 5

#: Called as progress(bytes_done, bytes_total) for the files this fetch downloads.
ProgressCallback = Callable[[int, int], None]


class FetchError(UfoError):
    """Files cannot be fetched or checked."""


class ChecksumMismatchError(FetchError):
    """A downloaded file is not the pinned one (corrupted transfer, changed mirror or wrong pin)."""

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


class DownloadError(FetchError):
    """The source answered but did not deliver a file (HTTP error, missing file on a file:// mirror)."""

    def __init__(self, file: str, url: str, reason: str):
        self.file = file
        self.url = url
        super().__init__(f"{file}: cannot download {url}: {reason}")


class OfflineError(FetchError):
    """The host could not be reached at all; the message says how to get the missing files by hand.

    `missing` holds (local name, URL) pairs; `alternative` completes the sentence "place them in <directory>,
    or …" with the other way the caller knows of (e.g. copying an existing folder there)."""

    def __init__(
        self,
        host: str,
        reason: str,
        directory: Path,
        missing: list[tuple[str, str]],
        base_url: str,
        alternative: str = "copy a folder that already holds them there",
    ):
        self.host = host
        self.directory = directory
        self.missing = [dest for dest, _ in missing]
        if len(missing) <= _MISSING_SHOWN:
            listed = [f"  {dest} from {url}" for dest, url in missing]
        else:  # one line a folder: the URLs all start with base_url, which is said once
            folders: dict[str, int] = {}
            for dest, _ in missing:
                folder = str(PurePosixPath(dest).parent)
                folders[folder] = folders.get(folder, 0) + 1
            listed = [f"  {n} in {'the top folder' if folder == '.' else folder + '/'}"
                      for folder, n in sorted(folders.items())] + [f"  each at {base_url} + its path"]
        lines = "\n".join(listed)
        super().__init__(
            f"cannot reach {host} ({reason}); you appear to be offline.\n"
            f"Still missing {len(missing)} file(s) in {directory}:\n{lines}\n"
            f"Download them by hand into that folder (same layout), or {alternative}."
        )


@dataclass(frozen=True)
class RemoteFile:
    """One file to fetch: its path inside the target folder, its URL, and the size and hash it must have."""

    dest: str
    url: str
    bytes: int
    sha256: str

    def __post_init__(self) -> None:
        # Checked here too, not only by the callers' models: nothing may be written outside the folder.
        check_relative_path(self.dest, "target folder")


@dataclass(frozen=True)
class FetchOutcome:
    """What `fetch_files` did: files downloaded now, files already present and intact, bytes transferred."""

    downloaded: list[str]
    skipped: list[str]
    bytes_downloaded: int


class _Unreachable(Exception):
    """The host did not answer; `fetch_files` adds the list of missing files and raises OfflineError."""

    def __init__(self, host: str, reason: str):
        super().__init__(host, reason)
        self.host = host
        self.reason = reason


def check_relative_path(path: str, folder: str) -> str:
    """`path` if it is a relative POSIX path that stays inside `folder` (named in the error), else ValueError.
    A pinned list or a mirror must never be able to write outside the folder it fills."""
    parts = PurePosixPath(path).parts
    if not parts or path.startswith("/") or "\\" in path or any(p in (".", "..") for p in parts):
        raise ValueError(f"'{path}' must be a relative POSIX path inside the {folder}")
    return path


def scheme_ok(url: str) -> bool:
    return urlparse(url).scheme in URL_SCHEMES


def check_base_url(url: str) -> str:
    """`url` if it can prefix relative file paths (known scheme, trailing '/'), else ValueError."""
    if not scheme_ok(url):
        raise ValueError(f"URL scheme must be one of {', '.join(URL_SCHEMES)}")
    if not url.endswith("/"):
        raise ValueError("must end with '/' (file source paths are appended to it)")
    return url


def join_url(base: str, path: str) -> str:
    """`path` (relative, POSIX) below the URL folder `base`, percent-encoded."""
    return base.rstrip("/") + "/" + quote(path)


def sha256_of(path: Path) -> str:
    with path.open("rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def is_intact(path: Path, size: int, sha256: str) -> bool:
    """True if the file has the pinned size and hash (size first: it is free and usually decides)."""
    return path.is_file() and path.stat().st_size == size and sha256_of(path) == sha256


def fetch_files(
    files: Sequence[RemoteFile],
    directory: Path,
    *,
    base_url: str,
    alternative: str,
    timeout: float = 30,
    progress: ProgressCallback | None = None,
) -> FetchOutcome:
    """Download into `directory` every file that is not already present and intact, verifying each one.

    `base_url` is only named in an offline error, as where the files not listed one by one come from;
    `alternative` is that error's second way of getting the files (see `OfflineError`).
    """
    todo = [f for f in files if not is_intact(directory / f.dest, f.bytes, f.sha256)]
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
            _download(file, directory / file.dest, timeout, advance)
        except _Unreachable as exc:
            missing = [(f.dest, f.url) for f in todo[i:]]
            raise OfflineError(exc.host, exc.reason, directory, missing, base_url, alternative) from None
    todo_dests = {f.dest for f in todo}
    return FetchOutcome(
        downloaded=[f.dest for f in todo],
        skipped=[f.dest for f in files if f.dest not in todo_dests],
        bytes_downloaded=total,
    )


def _download(file: RemoteFile, target: Path, timeout: float, advance: Callable[[int], None]) -> None:
    """Stream the file to a temp file beside `target`, verify it, and rename it into place."""
    target.parent.mkdir(parents=True, exist_ok=True)
    # A stale copy that failed verification must not stay under the real name if this download fails too.
    target.unlink(missing_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as out:
            actual_sha256, actual_bytes = _stream(file.url, out, timeout, advance, file.dest)
            out.flush()
            os.fsync(out.fileno())
        if actual_bytes != file.bytes or actual_sha256 != file.sha256:
            raise ChecksumMismatchError(
                file.dest,
                file.url,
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
    request = Request(url, headers={"User-Agent": "ufo-fetch"})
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


class PinnedSource(StrictModel):
    """Provenance shared by everything ufo downloads: a repository at a pinned commit, served from `base_url`."""

    repo: str = Field(min_length=1)
    commit: str = Field(pattern=SHA1_PATTERN)
    license: str = Field(min_length=1)
    base_url: str

    @field_validator("base_url")
    @classmethod
    def _url_prefix(cls, url: str) -> str:
        return check_base_url(url)


def repeated(values: Sequence[str]) -> list[str]:
    """The values that occur more than once, sorted."""
    return sorted({v for v in values if values.count(v) > 1})
