"""Robot descriptions: the RobotSpec contract, MJCF loading and validation, collision simplification."""

from ufo_core.robot.spec import (
    ActionRule,
    ExtendedBody,
    JointSpec,
    KeyBodies,
    MjcfSource,
    PdRule,
    RobotSpec,
)

__all__ = ["ActionRule", "ExtendedBody", "JointSpec", "KeyBodies", "MjcfSource", "PdRule", "RobotSpec"]
