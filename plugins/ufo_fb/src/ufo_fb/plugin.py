"""Entry point module: registers the FB agent."""

from ufo_core.registry import hookimpl


@hookimpl
def ufo_agents():
    from ufo_fb.agent import FBAgent

    return [FBAgent]
