"""Entry point module: registers the TeCH agent."""

from ufo_core.registry import hookimpl


@hookimpl
def ufo_agents():
    from ufo_tech.agent import TeCHAgent

    return [TeCHAgent]
