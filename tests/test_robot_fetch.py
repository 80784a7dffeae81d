"""`ufo robot fetch` download logic, against file:// mirrors and a loopback HTTP server; never the internet."""

from __future__ import annotations

import hashlib
import json
import socket
from pathlib import Path

import mujoco
import pytest

from tests.shared_data import shared_reason
from ufo_core.download import ChecksumMismatchError, DownloadError, FetchError, OfflineError
from ufo_core.robot.fetch import (
    METADATA_NAME,
    RobotDownload,
    RobotFile,
    cached_mjcf,
    fetch_robot,
    robot_dir,
)

#: The Booster K1 model shared with this workspace (BSD-3-Clause, Booster Robotics), next to the repo.
SHARED_K1 = Path(__file__).resolve().parents[1].parent / "shared" / "robots" / "booster_k1"
needs_k1 = pytest.mark.skipif(not (SHARED_K1 / "K1_22dof.xml").is_file(),
                              reason=shared_reason("the Booster K1 model", "robots/booster_k1"))

#: A tiny robot: an MJCF whose one mesh lives in a subfolder, as manufacturers lay their models out.
TINY_MJCF = b"""<mujoco>
  <compiler meshdir="meshes/"/>
  <asset><mesh name="cube" file="cube.obj"/></asset>
  <worldbody><body name="base"><freejoint/><geom type="mesh" mesh="cube"/></body></worldbody>
</mujoco>
"""
TINY_MESH = b"".join(f"v {x} {y} {z}\n".encode() for x in (0, 1) for y in (0, 1) for z in (0, 1)) + (
    b"f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n")
TINY_FILES = {"tiny.xml": TINY_MJCF, "meshes/cube.obj": TINY_MESH}
UNUSED_URL = "http://127.0.0.1:9/"


@pytest.fixture(autouse=True)
def _no_user_overrides(monkeypatch: pytest.MonkeyPatch) -> None:
    """A robot dir set in the developer's shell must not redirect these tests."""
    monkeypatch.delenv("UFO_ROBOT_DIR", raising=False)


def _pin(files: dict[str, bytes], base_url: str = UNUSED_URL, mjcf: str = "tiny.xml") -> RobotDownload:
    return RobotDownload(repo="example/robots", commit="1" * 40, license="BSD-3-Clause", base_url=base_url,
                         mjcf=mjcf, files=[RobotFile(path=p, bytes=len(d), sha256=hashlib.sha256(d).hexdigest())
                                           for p, d in files.items()])


def _pin_folder(folder: Path, mjcf: str) -> RobotDownload:
    """A download pinning the MJCF and every mesh in `folder/meshes`, hashed now."""
    paths = [mjcf, *sorted(str(p.relative_to(folder)) for p in (folder / "meshes").iterdir())]
    return _pin({p: (folder / p).read_bytes() for p in paths}, mjcf=mjcf)


def _write(root: Path, files: dict[str, bytes]) -> Path:
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    return root


def _files_in(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file())


@pytest.fixture
def served(tmp_path: Path) -> Path:
    """Folder the HTTP server serves: the tiny robot under `robots/tiny/`."""
    root = tmp_path / "served"
    _write(root / "robots" / "tiny", TINY_FILES)
    return root


@pytest.fixture
def server_url(served: Path, http_serve) -> str:
    return http_serve(served)


@needs_k1
def test_file_mirror_fetches_a_model_that_compiles(tmp_path: Path) -> None:
    download = _pin_folder(SHARED_K1, "K1_22dof.xml")
    assert cached_mjcf("booster-k1", download, tmp_path) is None
    mjcf = fetch_robot("booster-k1", download, tmp_path, base_url=SHARED_K1.as_uri())
    assert mjcf == tmp_path / "booster-k1" / "K1_22dof.xml" == cached_mjcf("booster-k1", download, tmp_path)
    assert mujoco.MjModel.from_xml_path(str(mjcf)).nu == 22  # the meshes were found where the MJCF expects them
    meta = json.loads((mjcf.parent / METADATA_NAME).read_text())
    assert meta["robot"] == "booster-k1" and meta["license"] == "BSD-3-Clause" and meta["commit"] == "1" * 40
    assert _files_in(mjcf.parent) == sorted([*(f.path for f in download.files), METADATA_NAME])


def test_http_fetch_places_files_and_skips_them_next_time(tmp_path: Path, server_url: str, served: Path) -> None:
    download = _pin(TINY_FILES, base_url=f"{server_url}/robots/tiny/")
    seen: list[tuple[int, int]] = []
    mjcf = fetch_robot("tiny", download, tmp_path, progress=lambda done, total: seen.append((done, total)))
    total = sum(len(d) for d in TINY_FILES.values())
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert mujoco.MjModel.from_xml_path(str(mjcf)).ngeom == 1
    for rel, data in TINY_FILES.items():
        assert (tmp_path / "tiny" / rel).read_bytes() == data
    # With the source gone, a second fetch must find everything in place and download nothing.
    for rel in TINY_FILES:
        (served / "robots" / "tiny" / rel).unlink()
    seen.clear()
    assert fetch_robot("tiny", download, tmp_path, progress=lambda done, total: seen.append((done, total))) == mjcf
    assert seen == [(0, 0)]


def test_damaged_cache_is_not_used_and_is_repaired(tmp_path: Path, server_url: str) -> None:
    download = _pin(TINY_FILES, base_url=f"{server_url}/robots/tiny/")
    mjcf = fetch_robot("tiny", download, tmp_path)
    (mjcf.parent / "meshes" / "cube.obj").write_bytes(b"edited")
    assert cached_mjcf("tiny", download, tmp_path) is None
    assert fetch_robot("tiny", download, tmp_path) == cached_mjcf("tiny", download, tmp_path) == mjcf


def test_checksum_mismatch_leaves_nothing(tmp_path: Path, served: Path) -> None:
    cache = tmp_path / "cache"
    (served / "robots" / "tiny" / "tiny.xml").write_bytes(TINY_MJCF + b"<!-- changed -->\n")
    download = _pin(TINY_FILES)
    with pytest.raises(ChecksumMismatchError) as info:
        fetch_robot("tiny", download, cache, base_url=(served / "robots" / "tiny").as_uri())
    assert "tiny.xml" in str(info.value) and download.files[0].sha256 in str(info.value)
    assert _files_in(cache) == []  # the MJCF comes first: no file, no temp file, no metadata
    assert cached_mjcf("tiny", download, cache) is None


def test_mismatch_of_a_later_file_keeps_only_verified_files(tmp_path: Path, served: Path) -> None:
    cache = tmp_path / "cache"
    (served / "robots" / "tiny" / "meshes" / "cube.obj").write_bytes(b"v 0 0 0\n")
    download = _pin(TINY_FILES)
    with pytest.raises(ChecksumMismatchError, match=r"meshes/cube\.obj"):
        fetch_robot("tiny", download, cache, base_url=(served / "robots" / "tiny").as_uri())
    assert _files_in(cache) == ["tiny/tiny.xml"]
    assert cached_mjcf("tiny", download, cache) is None


def test_file_mirror_missing_a_file_names_it(tmp_path: Path, served: Path) -> None:
    (served / "robots" / "tiny" / "meshes" / "cube.obj").unlink()
    with pytest.raises(DownloadError, match=r"meshes/cube\.obj"):
        fetch_robot("tiny", _pin(TINY_FILES), tmp_path, base_url=(served / "robots" / "tiny").as_uri())


def test_unreachable_mirror_says_offline_and_how_to_get_the_files(tmp_path: Path) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        host = f"127.0.0.1:{sock.getsockname()[1]}"
    with pytest.raises(OfflineError) as info:
        fetch_robot("tiny", _pin(TINY_FILES), tmp_path, base_url=f"http://{host}/k1", timeout=2)
    message = str(info.value)
    assert f"cannot reach {host}" in message and "offline" in message
    assert f"http://{host}/k1/meshes/cube.obj" in message and str(tmp_path / "tiny") in message
    assert "checkout of example/robots at commit " + "1" * 40 in message
    assert sorted(info.value.missing) == sorted(TINY_FILES)


def test_offline_k1_counts_the_missing_files_and_gives_the_mirror_form_that_works(tmp_path: Path) -> None:
    """The real K1 pin (25 files) against a host that refuses: one line a folder with its count, the base URL
    once and whole on its own line, and the `--mirror` command naming the model folder of a checkout."""
    from ufo_robots.k1 import K1_DOWNLOAD

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        base = f"http://127.0.0.1:{sock.getsockname()[1]}/booster_assets/robots/K1/"
    with pytest.raises(OfflineError) as info:
        fetch_robot("booster-k1", K1_DOWNLOAD, tmp_path, base_url=base, timeout=2)
    lines = str(info.value).splitlines()
    assert f"Still missing 25 file(s) in {tmp_path / 'booster-k1'}:" in lines
    assert "  1 in the top folder" in lines and "  24 in meshes/" in lines
    assert f"  each at {base} + its path" in lines
    assert "  ufo robot fetch booster-k1 --mirror file:///PATH/TO/booster_assets/robots/K1" in lines
    assert not any(".STL" in line for line in lines)  # counted, not four of them named


@needs_k1
def test_mirror_wants_the_model_folder_not_the_level_above(tmp_path: Path) -> None:
    """What `--mirror`'s help and the offline error say: the folder holding the MJCF works (the shared copy
    is that folder of booster_assets at the pinned commit); the level above it does not."""
    from ufo_robots.k1 import K1_DOWNLOAD

    with pytest.raises(DownloadError, match="cannot download"):
        fetch_robot("booster-k1", K1_DOWNLOAD, tmp_path, base_url=SHARED_K1.parent.as_uri())
    assert fetch_robot("booster-k1", K1_DOWNLOAD, tmp_path, base_url=SHARED_K1.as_uri()).is_file()


def test_cache_root_comes_from_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UFO_ROBOT_DIR", str(tmp_path / "robots"))
    assert robot_dir("tiny") == tmp_path / "robots" / "tiny"
    monkeypatch.delenv("UFO_ROBOT_DIR")
    assert robot_dir("tiny") == Path("~/.cache/ufo/robots/tiny").expanduser()


def test_pins_and_names_are_checked() -> None:
    with pytest.raises(ValueError, match="inside the robot folder"):
        RobotFile(path="../escape.xml", bytes=1, sha256="0" * 64)
    with pytest.raises(ValueError, match="not one of the files"):
        _pin(TINY_FILES, mjcf="other.xml")
    with pytest.raises(ValueError, match="must end with '/'"):
        _pin(TINY_FILES, base_url="https://example.org/robots")
    with pytest.raises(FetchError, match="not a robot name"):
        robot_dir("../elsewhere")
    with pytest.raises(FetchError, match="scheme"):
        fetch_robot("tiny", _pin(TINY_FILES), base_url="ftp://example.org/tiny/")
