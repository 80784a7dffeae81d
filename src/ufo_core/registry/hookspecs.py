"""Hook specifications: what a ufo plugin can provide.

A plugin is a module named by an entry point in the `ufo` group; it implements any of these hooks with the
`ufo_core.registry.hookimpl` marker. Each hook returns a list, so one module can register several things;
each object is checked against its contract when the plugin loads (`ufo_core.registry.conformance`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from ufo_core.protocols import Agent, MotionSource, Sampler
    from ufo_core.robot.spec import RobotSpec

PROJECT = "ufo"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def ufo_agents() -> list[type[Agent]]:
    """Agent classes, not instances (each with a unique `name`, e.g. "fb"; the `Agent` protocol)."""


@hookspec
def ufo_robots() -> list[RobotSpec]:
    """Robot specs (each with a unique `name`, e.g. "g1"). Keep this cheap: no model compilation."""


@hookspec
def ufo_motion_sources() -> list[MotionSource]:
    """Motion file readers, as instances (each with a unique `name` and the file suffixes it reads; the
    `MotionSource` protocol)."""


@hookspec
def ufo_samplers() -> list[type[Sampler]]:
    """Sampler classes, not instances (each with a unique `name`, which `env.sampler` takes; the `Sampler`
    protocol)."""
