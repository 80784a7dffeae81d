"""Shared fixtures: the G1 robot and its training simulation model, built once per test session (compiling
and fitting the colliders takes a few seconds; tests that change a model work on a copy), and a real HTTP
server on loopback for download tests. The session's header says whether the shared data is there.

Tests that need real data read it from `../shared` beside the clone (motion datasets and the Booster K1
model, under their own licenses, never copied into the repository); without it they skip, each saying what
it needs (README.md, "Tests"). Everything else runs on the synthesised motions and the robots' own models."""

import threading
from collections.abc import Callable, Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from ufo_robots.g1 import g1_spec

from ufo_core.robot.model import RobotModel
from ufo_core.sim.model_builder import SimModel, build_sim_model

#: The shared data folder beside the clone.
SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def pytest_report_header(config: pytest.Config) -> str:
    """Say up front whether the tests that need real data will run or skip."""
    if SHARED.is_dir():
        return f"shared data: {SHARED} (the tests on real motion data and the Booster K1 model run)"
    return (f"shared data: none at {SHARED}: the tests on real motion data and the Booster K1 model skip "
            "(README.md, Tests)")


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel.load(g1_spec())


@pytest.fixture(scope="session")
def sim(robot: RobotModel) -> SimModel:
    return build_sim_model(robot)


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture
def http_serve() -> Iterator[Callable[[Path], str]]:
    """`http_serve(folder)` serves `folder` over HTTP on 127.0.0.1 and returns the base URL; stopped after the
    test."""
    running: list[tuple[ThreadingHTTPServer, threading.Thread]] = []

    def serve(directory: Path) -> str:
        server = ThreadingHTTPServer(("127.0.0.1", 0), partial(_QuietHandler, directory=str(directory)))
        thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
        thread.start()
        running.append((server, thread))
        return f"http://127.0.0.1:{server.server_port}"

    yield serve
    for server, thread in running:
        server.shutdown()
        server.server_close()
        thread.join()
