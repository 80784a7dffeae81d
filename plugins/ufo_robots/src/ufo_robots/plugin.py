"""Entry point module: registers this distribution's robots."""

from ufo_core.registry import hookimpl
from ufo_robots.g1 import g1_spec


@hookimpl
def ufo_robots():
    return [g1_spec()]
