"""Shared fixtures: the G1 robot and its training simulation model, built once per test session (compiling
and fitting the colliders takes a few seconds). Tests that change a model work on a copy."""

import pytest
from ufo_robots.g1 import g1_spec

from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import SimModel, build_sim_model


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel.load(g1_spec())


@pytest.fixture(scope="session")
def sim(robot: RobotModel) -> SimModel:
    return build_sim_model(robot)
