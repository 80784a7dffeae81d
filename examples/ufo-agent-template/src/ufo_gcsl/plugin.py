"""Entry point module (pyproject: `[project.entry-points.ufo]`): registers the agent with ufo's registry.

ufo calls the hook when it discovers plugins; if it raises (e.g. the agent module fails to import), `ufo plugins`
shows this plugin as BROKEN with the error and every other plugin still loads.
"""

from ufo_core.registry import hookimpl


@hookimpl
def ufo_agents():
    from ufo_gcsl.agent import GCSLAgent

    return [GCSLAgent]
