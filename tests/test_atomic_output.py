"""`atomic_output`: the target is the old file or the complete new one, and no temporary file is left."""

from __future__ import annotations

import os
from fnmatch import fnmatch

import pytest

from ufo_core.atomic import atomic_output
from ufo_core.config import atomic_write_text

TEMP_GLOB = ".*.partial*"  # what tests/test_sampler.py and tests/test_motion_resample_cache.py look for


def test_success_replaces_the_content(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text("old\n")
    with atomic_output(path) as tmp:
        tmp.write_text("new\n")
        assert path.read_text() == "old\n"  # not visible until the block ends
    assert path.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_an_error_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text("old\n")
    with pytest.raises(RuntimeError, match="half-way"), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("half-way")
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_an_error_before_any_file_creates_nothing(tmp_path):
    path = tmp_path / "data.csv"
    with pytest.raises(KeyError), atomic_output(path):
        raise KeyError("x")
    assert list(tmp_path.iterdir()) == []


def test_the_temp_path_is_a_hidden_sibling_that_keeps_the_suffix(tmp_path):
    path = tmp_path / "clip.mp4"
    with atomic_output(path) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".mp4"
        assert tmp.name.startswith(".") and str(os.getpid()) in tmp.name
        assert fnmatch(tmp.name, TEMP_GLOB)
        tmp.write_bytes(b"x")
        assert list(tmp_path.glob(TEMP_GLOB)) == [tmp]  # the tests' leftover glob would see it
    with atomic_output(tmp_path / "latest") as tmp:  # no suffix
        assert fnmatch(tmp.name, TEMP_GLOB) and tmp.suffix == ".partial"
        tmp.write_text("x")


def test_a_missing_parent_folder_is_created(tmp_path):
    path = tmp_path / "a" / "b" / "out.bin"
    with atomic_output(path) as tmp:
        tmp.write_bytes(b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"


def test_atomic_write_text_uses_it(tmp_path):
    path = tmp_path / "sub" / "manifest.yaml"
    atomic_write_text(path, "a: 1\n")
    atomic_write_text(path, "a: 2\n")
    assert path.read_text() == "a: 2\n"
    assert [p.name for p in path.parent.iterdir()] == ["manifest.yaml"]
