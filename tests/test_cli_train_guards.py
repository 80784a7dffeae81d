"""`ufo train` refuses what would mix, ignore or misread a run, with one clean error line each (real
subprocesses on a real small run): a fresh run into a folder that holds one, options `--resume` would not
apply, a resume that has nothing left to do, a manifest of another robot, a config file of another algorithm;
and a damaged checkpoint is named as such by `--resume`, `ufo eval` and `ufo export`, with what else the run
keeps, and leaves no empty result folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from tests.test_cli_train import SMALL, _ufo
from ufo_core.registry import get_registry
from ufo_core.train.config import resolve_run_config


def _fails(result, *needles: str) -> str:
    """The failed command's output: exit code 2, no traceback, every needle in it."""
    text = " ".join((result.stderr + result.stdout).split())
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-3000:]
    for needle in needles:
        assert needle in text, text
    return text


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A finished FB run of 512 env steps with checkpoints at 256 and 512 (both kept)."""
    root = tmp_path_factory.mktemp("guards")
    result = _ufo("train", "--algo", "fb", "--preset", "tiny", "--num-envs", "4", "--env-steps", "512",
                  "--out", "run", *SMALL, "--set", "train.checkpoint_every=256", cwd=root)
    assert result.returncode == 0, result.stderr + result.stdout
    return root / "run"


def test_a_fresh_run_into_a_run_folder_is_refused_and_the_run_is_untouched(run: Path):
    before = {p.relative_to(run): p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    result = _ufo("train", "--algo", "tech", "--env-steps", "16", "--out", "run", cwd=run.parent)
    _fails(result, "already holds a run", "config.yaml", "--resume run")
    after = {p.relative_to(run): p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    assert after == before


def test_resume_refuses_options_it_would_not_apply(run: Path):
    result = _ufo("train", "--resume", "run", "--env-steps", "768", "--set", "agent.lr_f=1e-3", "--robot", "h1",
                  cwd=run.parent)
    _fails(result, "--robot", "--set agent.lr_f=1e-3", "would not apply")
    # the stored replay was built with the run's buffer size: a train key that the saved state fixes is refused
    result = _ufo("train", "--resume", "run", "--env-steps", "768", "--set", "train.buffer_size=8192",
                  cwd=run.parent)
    _fails(result, "--set train.buffer_size=8192", "train.max_seconds")


def test_resume_with_nothing_left_to_do_says_so(run: Path):
    _fails(_ufo("train", "--resume", "run", cwd=run.parent), "already at env step 512", "--env-steps")
    _fails(_ufo("train", "--resume", "run", "--env-steps", "256", cwd=run.parent), "already at env step 512")


def test_resume_of_a_folder_that_is_no_run(tmp_path: Path):
    (tmp_path / "empty").mkdir()
    _fails(_ufo("train", "--resume", "empty", cwd=tmp_path), "not a run folder", "config.yaml")


def test_a_manifest_of_another_robot_is_refused(tmp_path: Path):
    clip = tmp_path / "clip.csv"
    clip.write_text("0,0,0.8,0,0,0,1\n")  # never read: the robot check comes first
    manifest = {"robot": "h1", "datasets": [{"name": "d", "paths": [str(clip)], "fps": 30}]}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(manifest))
    result = _ufo("train", "--robot", "g1", "--data", "m.yaml", "--env-steps", "16", "--out", "r", cwd=tmp_path)
    _fails(result, "manifest is for robot 'h1'", "--robot h1")
    assert not (tmp_path / "r").exists()


def test_a_config_file_names_the_algorithm_unless_a_flag_does(tmp_path: Path):
    tech = get_registry().agent("tech")
    cfg = resolve_run_config(algo="tech", robot="g1", preset="tiny", presets=tech.presets(),
                             agent_config=tech.Config)
    cfg.dump(tmp_path / "tech.yaml")
    _fails(_ufo("train", "--config", "tech.yaml", "--algo", "fb", "--out", "r", cwd=tmp_path),
           "configures a 'tech' agent, not 'fb'", "drop --algo")
    fb = get_registry().agent("fb")
    with pytest.raises(Exception, match="configures a 'tech' agent"):
        resolve_run_config(algo="fb", robot="g1", preset="tiny", presets=fb.presets(), agent_config=fb.Config,
                           config_file=tmp_path / "tech.yaml")
    # without --algo the file's algorithm is used; its robot gives way to an explicit --robot
    named = resolve_run_config(algo="tech", robot="h1", preset="tiny", presets=tech.presets(),
                               agent_config=tech.Config, config_file=tmp_path / "tech.yaml")
    assert (named.algo, named.robot) == ("tech", "h1")


@pytest.mark.parametrize("damage", ["truncate agent.safetensors", "truncate trainer.json",
                                    "delete replay.safetensors", "flip agent.safetensors"])
def test_a_damaged_checkpoint_is_named_with_what_else_the_run_keeps(run: Path, tmp_path: Path, damage: str):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    action, name = damage.split()
    target = copy / "checkpoints" / "step_000000000512" / name
    if action == "truncate":
        target.write_bytes(target.read_bytes()[:40])
    elif action == "flip":  # still a readable safetensors file: only its SHA-256 in checkpoint.json tells
        data = bytearray(target.read_bytes())
        data[-4096:] = bytes(b ^ 0xFF for b in data[-4096:])
        target.write_bytes(bytes(data))
    else:
        target.unlink()
    part = name.split(".")[0]
    _fails(_ufo("train", "--resume", "run", "--env-steps", "768", cwd=tmp_path),
           "step_000000000512 is damaged", f"its {part} part", "step_000000000256")
    if part != "replay":  # evaluation and export read only the agent and the trainer counters
        _fails(_ufo("eval", "run", "--videos", "0", "--suite", "tracking", cwd=tmp_path), "is damaged")
        assert not (copy / "eval").exists()  # no empty result folder left behind
        _fails(_ufo("export", "run", cwd=tmp_path), "is damaged")


def test_a_misspelt_key_names_the_nearest_valid_one(tmp_path: Path):
    result = _ufo("train", "--env-steps", "16", "--set", "agent.lr_ff=1e-4", "--out", "run", cwd=tmp_path)
    _fails(result, "field 'agent.lr_ff'", "unknown key 'lr_ff': did you mean 'lr_f'", "Rename it")
    assert not (tmp_path / "run").exists()


def test_a_motion_file_as_data_names_the_import_command(tmp_path: Path):
    (tmp_path / "clip.csv").write_text("0.0,0.0,0.79\n")
    result = _ufo("train", "--env-steps", "16", "--data", "clip.csv", "--out", "run", cwd=tmp_path)
    _fails(result, "clip.csv is not a manifest", "ufo data import mine=", "clip.csv --robot g1 --fps 30 --out "
           "manifest.yaml", "then pass manifest.yaml")
