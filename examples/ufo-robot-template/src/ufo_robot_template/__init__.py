"""A template ufo robot plugin: a small primitive-built biped ("template-biped") and its RobotSpec."""

__version__ = "0.1.0"
