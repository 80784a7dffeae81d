"""The entry-point module (`[project.entry-points.ufo]` in pyproject.toml): ufo imports it and calls its hooks."""

from ufo_core.registry import hookimpl
from ufo_robot_template.spec import template_biped_spec


@hookimpl
def ufo_robots():
    """Robot specs this distribution registers (one here; return several if you ship a family)."""
    return [template_biped_spec()]
