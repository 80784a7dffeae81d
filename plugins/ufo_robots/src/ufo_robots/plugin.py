"""Entry point module: registers this distribution's robots."""

from ufo_core.registry import hookimpl
from ufo_robots.g1 import g1_spec
from ufo_robots.h1 import h1_spec
from ufo_robots.k1 import k1_spec
from ufo_robots.t1 import t1_spec


@hookimpl
def ufo_robots():
    return [g1_spec(), h1_spec(), t1_spec(), k1_spec()]
