"""`ufo data fetch` download logic, against a loopback HTTP server and file:// mirrors; never the internet."""

from __future__ import annotations

import hashlib
import json
import re
import socket
from pathlib import Path

import pytest

from tests.shared_data import shared_reason
from ufo_core.errors import UfoError
from ufo_core.motion.datasets import (
    CATALOG_PATH,
    METADATA_NAME,
    Catalog,
    ChecksumMismatchError,
    Dataset,
    DatasetError,
    DatasetFile,
    DownloadError,
    OfflineError,
    UnknownDatasetError,
    dataset_dir,
    fetch_dataset,
    list_datasets,
    load_catalog,
    verify_dataset,
)

#: The offline copy of the real data, next to the repo (tests run from the repo root).
SHARED_MOTIONS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "motions"
needs_shared = pytest.mark.skipif(not SHARED_MOTIONS.is_dir(),
                                  reason=shared_reason("the real datasets", "data/motions"))

#: Source URL for tests that must fail (or use a mirror) before any request; port 9 is "discard".
UNUSED_URL = "http://127.0.0.1:9"
FILES = {"clips/walk.csv": b"0,0,0.8,0,0,0,1\n" * 50, "run.csv": b"1,2,3\n" * 7}


@pytest.fixture(autouse=True)
def _no_user_overrides(monkeypatch: pytest.MonkeyPatch) -> None:
    """A mirror or data dir set in the developer's shell must not redirect these tests."""
    monkeypatch.delenv("UFO_DATASET_MIRROR", raising=False)
    monkeypatch.delenv("UFO_DATA_DIR", raising=False)


@pytest.fixture
def server_root(tmp_path: Path) -> Path:
    """Directory the HTTP server serves; the test dataset's source files live under `repo/`."""
    root = tmp_path / "served"
    for rel, data in FILES.items():
        path = root / "repo" / "src" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


@pytest.fixture
def server_url(server_root: Path, http_serve) -> str:
    return http_serve(server_root)


def _catalog(base_url: str) -> Catalog:
    files = [
        DatasetFile(source=f"src/{rel}", dest=rel, bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
        for rel, data in FILES.items()
    ]
    dataset = Dataset(
        name="tiny",
        robot="test_bot",
        description="two small files",
        license="CC-BY-4.0",
        license_note="test data",
        repo="example/tiny",
        commit="0" * 40,
        base_url=f"{base_url}/repo/",
        format="csv36_lafan",
        fps=30.0,
        files=files,
    )
    return Catalog(catalog_version=7, datasets=[dataset])


def _leftovers(directory: Path) -> list[Path]:
    return [p for p in directory.rglob("*") if p.name.endswith(".part")]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_fetch_places_files_and_metadata(tmp_path: Path, server_url: str) -> None:
    seen: list[tuple[int, int]] = []
    result = fetch_dataset(
        "tiny", tmp_path / "data", catalog=_catalog(server_url), progress=lambda d, t: seen.append((d, t))
    )

    directory = tmp_path / "data" / "tiny"
    assert result.directory == directory
    assert sorted(result.downloaded) == sorted(FILES) and result.skipped == [] and result.complete
    for rel, data in FILES.items():
        assert (directory / rel).read_bytes() == data
    total = sum(len(d) for d in FILES.values())
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert result.bytes_downloaded == total

    meta = json.loads((directory / METADATA_NAME).read_text())
    assert meta["dataset"] == "tiny" and meta["catalog_version"] == 7 and meta["license"] == "CC-BY-4.0"
    assert meta["complete"] is True
    assert {f["dest"]: f["sha256"] for f in meta["files"]} == {
        rel: hashlib.sha256(data).hexdigest() for rel, data in FILES.items()
    }
    assert verify_dataset("tiny", tmp_path / "data", catalog=_catalog(server_url)).complete


def test_refetch_skips_present_files(tmp_path: Path, server_url: str, server_root: Path) -> None:
    catalog = _catalog(server_url)
    fetch_dataset("tiny", tmp_path, catalog=catalog)
    # Removing the source proves nothing is downloaded the second time.
    (server_root / "repo" / "src" / "run.csv").unlink()
    again = fetch_dataset("tiny", tmp_path, catalog=catalog)
    assert again.downloaded == [] and sorted(again.skipped) == sorted(FILES) and again.bytes_downloaded == 0


def test_refetch_replaces_a_damaged_local_file(tmp_path: Path, server_url: str) -> None:
    catalog = _catalog(server_url)
    fetch_dataset("tiny", tmp_path, catalog=catalog)
    (tmp_path / "tiny" / "run.csv").write_bytes(b"edited")
    assert verify_dataset("tiny", tmp_path, catalog=catalog).corrupt == ["run.csv"]
    again = fetch_dataset("tiny", tmp_path, catalog=catalog)
    assert again.downloaded == ["run.csv"]
    assert (tmp_path / "tiny" / "run.csv").read_bytes() == FILES["run.csv"]


def test_corrupted_source_raises_checksum_error_and_places_nothing(
    tmp_path: Path, server_url: str, server_root: Path
) -> None:
    (server_root / "repo" / "src" / "run.csv").write_bytes(b"tampered\n")
    with pytest.raises(ChecksumMismatchError) as info:
        fetch_dataset("tiny", tmp_path, catalog=_catalog(server_url))
    message = str(info.value)
    assert "run.csv" in message
    assert hashlib.sha256(FILES["run.csv"]).hexdigest() in message
    assert hashlib.sha256(b"tampered\n").hexdigest() in message
    assert isinstance(info.value, UfoError)
    directory = tmp_path / "tiny"
    assert not (directory / "run.csv").exists()
    assert not (directory / METADATA_NAME).exists()
    assert _leftovers(directory) == []


def test_missing_file_on_server_names_it(tmp_path: Path, server_url: str, server_root: Path) -> None:
    (server_root / "repo" / "src" / "clips" / "walk.csv").unlink()
    with pytest.raises(DownloadError, match=r"clips/walk\.csv.*HTTP 404"):
        fetch_dataset("tiny", tmp_path, catalog=_catalog(server_url))
    assert _leftovers(tmp_path) == []


def test_unreachable_server_says_offline_and_lists_missing(tmp_path: Path) -> None:
    host = f"127.0.0.1:{_free_port()}"
    with pytest.raises(OfflineError) as info:
        fetch_dataset("tiny", tmp_path, catalog=_catalog(f"http://{host}"), timeout=2)
    message = str(info.value)
    assert f"cannot reach {host}" in message and "offline" in message
    assert str(tmp_path / "tiny") in message and "copy an existing dataset folder" in message
    assert f"http://{host}/repo/src/run.csv" in message
    assert sorted(info.value.missing) == sorted(FILES)
    assert _leftovers(tmp_path) == []


def test_silent_server_times_out_as_offline(tmp_path: Path) -> None:
    # Connections complete into the listen backlog but are never answered.
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        port = listener.getsockname()[1]
        with pytest.raises(OfflineError, match="timed out"):
            fetch_dataset("tiny", tmp_path, catalog=_catalog(f"http://127.0.0.1:{port}"), timeout=0.3)


def test_unknown_dataset_lists_known_names(tmp_path: Path) -> None:
    with pytest.raises(UnknownDatasetError) as info:
        fetch_dataset("lafan1-g2", tmp_path)
    message = str(info.value)
    for name in ("lafan1-g1", "g1-moves", "mimickit-g1"):
        assert name in message
    assert "did you mean 'lafan1-g1'" in message


def test_only_rejects_unknown_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.csv"):
        fetch_dataset("tiny", tmp_path, catalog=_catalog(UNUSED_URL), only=["nope.csv"])


def test_mirror_from_env_with_name_placeholder(
    tmp_path: Path, server_url: str, server_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A mirror is laid out like a fetched dataset folder: <mirror>/<name>/<dest>.
    for rel, data in FILES.items():
        path = server_root / "mirror" / "tiny" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    monkeypatch.setenv("UFO_DATASET_MIRROR", f"{server_url}/mirror/{{name}}")
    monkeypatch.setenv("UFO_DATA_DIR", str(tmp_path / "env-root"))
    catalog = _catalog(UNUSED_URL)
    result = fetch_dataset("tiny", catalog=catalog)
    assert result.directory == tmp_path / "env-root" / "tiny" == dataset_dir("tiny")
    assert verify_dataset("tiny", catalog=catalog).complete


def test_mirror_scheme_is_checked(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="scheme"):
        fetch_dataset("tiny", tmp_path, catalog=_catalog(UNUSED_URL), base_url="ftp://example.org/x")


def test_dest_outside_dataset_folder_is_rejected() -> None:
    with pytest.raises(ValueError, match="inside the dataset folder"):
        DatasetFile(source="a.csv", dest="../a.csv", bytes=1, sha256="0" * 64)


def test_real_catalog_is_valid() -> None:
    raw = json.loads(CATALOG_PATH.read_text())
    assert isinstance(raw["catalog_version"], int)
    datasets = list_datasets()
    names = {d.name for d in datasets}
    assert {"lafan1-g1", "lafan1-h1", "lafan1-h1-2", "g1-moves", "mimickit-g1"} <= names
    for dataset in datasets:
        assert dataset.license and dataset.license_note
        assert dataset.base_url == f"https://raw.githubusercontent.com/{dataset.repo}/{dataset.commit}/"
        for file in dataset.files:
            assert re.fullmatch(r"[0-9a-f]{64}", file.sha256) and file.bytes > 0
    assert len(load_catalog().get("lafan1-g1").files) == 40


@needs_shared
@pytest.mark.parametrize(
    ("name", "folder", "count"), [("lafan1-g1", "lafan1_g1", 40), ("g1-moves", "g1_moves", 61)]
)
def test_catalog_hashes_match_local_copies(name: str, folder: str, count: int) -> None:
    dataset = load_catalog().get(name)
    assert len(dataset.files) == count
    for file in dataset.files:
        path = SHARED_MOTIONS / folder / file.dest
        assert path.stat().st_size == file.bytes, file.dest
        assert hashlib.sha256(path.read_bytes()).hexdigest() == file.sha256, file.dest


@needs_shared
def test_file_mirror_fetches_a_subset(tmp_path: Path) -> None:
    mirror = (SHARED_MOTIONS / "lafan1_g1").resolve().as_uri()
    wanted = ["walk1_subject1.csv", "run1_subject2.csv"]
    result = fetch_dataset("lafan1-g1", tmp_path, base_url=mirror, only=wanted)
    assert sorted(result.downloaded) == sorted(wanted) and not result.complete
    meta = json.loads((tmp_path / "lafan1-g1" / METADATA_NAME).read_text())
    assert sorted(f["dest"] for f in meta["files"]) == sorted(wanted) and meta["complete"] is False
    report = verify_dataset("lafan1-g1", tmp_path)
    assert sorted(report.ok) == sorted(wanted) and len(report.missing) == 38
