"""Shared fixtures: the G1 robot and its training simulation model, built once per test session (compiling
and fitting the colliders takes a few seconds; tests that change a model work on a copy), and a real HTTP
server on loopback for download tests."""

import threading
from collections.abc import Callable, Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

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
