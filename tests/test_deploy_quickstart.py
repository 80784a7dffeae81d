"""What a new user runs first: `ufo data export-synthetic` writes the robot's synthetic clips as CSV files that
`ufo deploy --source file:` reads as training reads them, and a `goals.json` of `ufo eval` is accepted as a
`goal:` source (a malformed one refused naming the field)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.test_deploy_runtime import deploy_setup
from ufo_core.cli.data import app
from ufo_core.deploy.motion_file import read_frames, read_poses
from ufo_core.errors import MotionDataError
from ufo_core.eval.goals import GoalPose, save_goals


@pytest.fixture(scope="module")
def contract(tmp_path_factory):
    return deploy_setup(tmp_path_factory).contract


def test_export_synthetic_writes_clips_deploy_plays(tmp_path, contract):
    result = CliRunner().invoke(app, ["export-synthetic", str(tmp_path), "--robot", "g1", "--seconds", "1"])
    assert result.exit_code == 0, result.output
    files = sorted(tmp_path.glob("*.csv"))
    assert {f.stem for f in files} >= {"stand", "squat", "wave"}
    for f in files:
        root_pos, root_quat, joint_pos, fps = read_frames(f, contract)
        assert fps == pytest.approx(50.0) and len(root_pos) == 51  # 1 s at 50 fps, both ends
        assert joint_pos.shape == (51, len(contract.robot.joint_names))
        np.testing.assert_allclose(np.linalg.norm(root_quat, axis=1), 1.0, atol=1e-6)


def test_a_goals_json_is_a_goal_source(tmp_path, contract):
    n = len(contract.robot.joint_names)
    default = np.asarray(contract.robot.default_pos)
    goals = [GoalPose(clip="c", dataset="d", split="train", frame=k, fps=50.0, joint_pos=(default + 0.1 * k).tolist(),
                      root_height=0.7 + 0.01 * k, root_quat=[1.0, 0.0, 0.0, 0.0], joint_speed=0.0, root_speed=0.0,
                      root_angular_speed=0.0) for k in range(2)]
    path = save_goals(tmp_path / "goals.json", goals)
    root_pos, root_quat, joint_pos = read_poses(path, contract)
    np.testing.assert_allclose(root_pos, [[0, 0, 0.7], [0, 0, 0.71]])
    np.testing.assert_allclose(joint_pos[1], default + 0.1)
    assert root_quat.shape == (2, 4) and joint_pos.shape == (2, n)
    data = json.loads(path.read_text())
    del data["goals"][1]["joint_pos"]
    path.write_text(json.dumps(data))
    with pytest.raises(MotionDataError, match=r"goals\.json.*'goals\.1'.*joint_pos"):
        read_poses(path, contract)
    data["format"] = "something-else"
    path.write_text(json.dumps(data))
    with pytest.raises(MotionDataError, match="goal-poses"):
        read_poses(path, contract)
