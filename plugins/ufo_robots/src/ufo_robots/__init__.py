"""Robot specs for ufo, registered through the `ufo` entry point (see `ufo_robots.plugin`)."""

__version__ = "0.1.0"
