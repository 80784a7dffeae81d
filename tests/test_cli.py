"""The README's main command and the data commands, run as a user runs them (real subprocesses)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.shared_data import shared_reason

LAFAN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions" / "lafan1_g1"


def _ufo(*args: str, cwd: Path, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "UFO_CACHE_DIR": str(cache), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "ufo_core", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def test_data_report_of_the_synthetic_default(tmp_path):
    result = _ufo("data", "report", "--out", "run", cwd=tmp_path, cache=tmp_path / "cache")
    assert result.returncode == 0, result.stderr
    assert "mujoco 4.0.1" in result.stderr  # the simulator stack is printed at start-up
    report = json.loads((tmp_path / "run" / "motion_report.json").read_text())
    assert report["format"] == "report" and report["robot"] == "g1"
    assert report["rows"][0]["clip"] == "synthetic/stand"
    assert all(r["synthetic"] and abs(r["foot_z_median_m"]) < 0.01 for r in report["rows"])
    assert (tmp_path / "run" / "motion_report.png").stat().st_size > 10_000
    manifest = yaml.safe_load((tmp_path / "run" / "manifest.yaml").read_text())
    assert manifest["format"] == "manifest" and len(manifest["clips"]) == 6


@pytest.mark.skipif(not LAFAN.is_dir(), reason=shared_reason("real LAFAN1 G1 clips", "data/motions/lafan1_g1"))
def test_import_then_report_the_manifest(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for name in ("walk1_subject1.csv", "run1_subject2.csv"):
        (data / name).symlink_to(LAFAN / name)
    # named by a glob: a folder's links leading out of it are refused (tests/test_hostile_inputs.py)
    result = _ufo("data", "import", f"lafan={data}/*.csv", "--fps", "lafan=30", "--robot", "g1", "--out", "m.yaml",
                  "--report", "rep", cwd=tmp_path, cache=tmp_path / "cache")
    assert result.returncode == 0, result.stderr
    manifest = yaml.safe_load((tmp_path / "m.yaml").read_text())
    assert [c["name"] for c in manifest["clips"]] == ["run1_subject2", "walk1_subject1"]
    assert all(len(c["sha256"]) == 64 for c in manifest["clips"])
    assert "walk1_subject1" in (tmp_path / "rep" / "motion_report.md").read_text()
    result = _ufo("data", "report", "--manifest", "m.yaml", "--out", "run", cwd=tmp_path, cache=tmp_path / "cache")
    assert result.returncode == 0, result.stderr
    assert "2 clips on g1" in result.stdout


def test_bad_input_is_one_line_not_a_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,0.8,0,0,0,1\n")
    result = _ufo("data", "inspect", str(bad), "--robot", "g1", "--fps", "30", cwd=tmp_path, cache=tmp_path / "c")
    assert result.returncode == 2
    assert "bad.csv" in result.stderr and "36" in result.stderr and "Traceback" not in result.stderr


def test_quickstart_runs_the_train_then_eval_commands_and_stops_at_the_first_failure(tmp_path):
    """`ufo quickstart` is `make quickstart`'s job (train, then evaluate), not a data report: into a folder
    that already holds a run it shows the `ufo train` line it runs, passes on its refusal and exit code,
    and never reaches `ufo eval`."""
    (tmp_path / "runs" / "quickstart").mkdir(parents=True)
    (tmp_path / "runs" / "quickstart" / "config.yaml").write_text("algo: fb\n")
    result = _ufo("quickstart", cwd=tmp_path, cache=tmp_path / "cache")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "$ ufo train --algo fb --robot g1 --preset tiny --out runs/quickstart" in result.stdout
    assert "already holds a run" in " ".join(result.stderr.split())
    assert "$ ufo eval" not in result.stdout
