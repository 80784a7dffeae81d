"""RobotSpec: everything ufo needs to know about a humanoid beyond its MJCF.

A spec is plain data (YAML-serialisable, strict). It names the actuated joints in control order with their
motor limits and armature, derives PD gains from armature when none are given, names the key bodies that
observations, rewards and metrics refer to, and declares "extended" bodies (a parent plus a fixed offset,
such as G1's virtual head) that can be used wherever a body name is expected.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from ufo_core.config import StrictModel
from ufo_core.errors import ConfigError
from ufo_core.formats import FORMAT_VERSIONS
from ufo_core.joint_names import canonical_joint_name
from ufo_core.robot.fetch import RobotDownload, cached_mjcf, robot_dir

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class MjcfSource(StrictModel):
    """Where the MJCF comes from. Tried in order: `env_var` (if set in the environment), `path`, the file
    `resource` inside the installed Python package `package`, then the copy of `download` that
    `ufo robot fetch NAME` put in the user cache. `hint` tells the user how to get it."""

    path: str | None = None
    env_var: str | None = None
    package: str | None = None
    resource: str | None = None
    download: RobotDownload | None = None
    hint: str = ""

    @model_validator(mode="after")
    def _some_location(self) -> MjcfSource:
        if not (self.path or self.env_var or (self.package and self.resource) or self.download):
            raise ValueError("give at least one of path, env_var, package + resource, or download")
        if bool(self.package) != bool(self.resource):
            raise ValueError("package and resource go together")
        return self

    def resolve(self, robot: str | None = None) -> Path:
        """Absolute path of the MJCF file; raises ConfigError listing every place that was tried. `robot` (the
        spec's name) names the user-cache folder of a fetched model."""
        tried: list[str] = []
        candidates: list[Path] = []
        if self.env_var:
            value = os.environ.get(self.env_var)
            tried.append(f"${self.env_var} ({'unset' if value is None else value})")
            if value:
                candidates.append(Path(value).expanduser())
        if self.path:
            tried.append(self.path)
            candidates.append(Path(self.path).expanduser())
        if self.package and self.resource:
            found = importlib.util.find_spec(self.package)
            if found is None or not found.submodule_search_locations:
                tried.append(f"package '{self.package}' (not installed)")
            else:
                root = Path(next(iter(found.submodule_search_locations)))
                tried.append(f"package '{self.package}': {self.resource}")
                candidates.append(root / self.resource)
        for candidate in candidates:
            if candidate.is_file():
                return candidate.resolve()
        if self.download is not None and robot is not None:
            fetched = cached_mjcf(robot, self.download)
            if fetched is not None:
                return fetched.resolve()
            tried.append(f"fetched copy in {robot_dir(robot)} (absent or incomplete)")
            where = f"${self.env_var}" if self.env_var else "`mjcf.path` in the robot spec"
            raise ConfigError(f"MJCF not found; tried {', '.join(tried)}. Either point {where} at your own MJCF, "
                              f"or run `ufo robot fetch {robot}` to download the pinned one ({self.download.repo} @ "
                              f"{self.download.commit[:8]}, {self.download.license}).", field="mjcf")
        hint = f" {self.hint}" if self.hint else ""
        raise ConfigError(f"MJCF not found; tried {', '.join(tried)}.{hint}", field="mjcf")


class PdRule(StrictModel):
    """Gains from reflected armature J: Kp = J·ω², Kd = 2ζ·J·ω with ω = 2π·natural_freq_hz."""

    natural_freq_hz: PositiveFloat = 10.0
    damping_ratio: PositiveFloat = 2.0

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self.natural_freq_hz


class JointSpec(StrictModel):
    """One actuated joint. `kp`/`kd` override the armature rule; `lower`/`upper` default to the MJCF range."""

    name: str
    default_pos: FiniteFloat = 0.0
    effort_limit: PositiveFloat
    velocity_limit: PositiveFloat
    armature: NonNegativeFloat
    kp: PositiveFloat | None = None
    kd: NonNegativeFloat | None = None
    lower: FiniteFloat | None = None
    upper: FiniteFloat | None = None

    @model_validator(mode="after")
    def _ordered_limits(self) -> JointSpec:
        if self.lower is not None and self.upper is not None and not self.lower < self.upper:
            raise ValueError(f"lower ({self.lower}) must be below upper ({self.upper})")
        if self.kp is None and self.armature == 0:
            raise ValueError("armature is 0 and no kp is given: the PD rule would give zero stiffness")
        return self


class ExtendedBody(StrictModel):
    """A virtual body rigidly attached to `parent` at `offset` (metres, in the parent's frame)."""

    name: str
    parent: str
    offset: list[FiniteFloat] = Field(min_length=3, max_length=3)


class KeyBodies(StrictModel):
    """Bodies that observations, rewards and metrics refer to by role. Any may be an extended body."""

    root: str
    torso: str
    head: str
    left_foot: str
    right_foot: str
    left_hand: str
    right_hand: str

    def by_role(self) -> dict[str, str]:
        return self.model_dump()


class ActionRule(StrictModel):
    """Maps a policy action ã (clipped to ±clip) to a joint target q* = q_default + s_j·ã.

    `effort_over_kp`: s_j = scale·effort_limit_j / Kp_j (the reference's rule: one unit of action is the
    fraction `scale` of the joint's torque budget). `constant`: s_j = scale.
    """

    rule: Literal["effort_over_kp", "constant"] = "effort_over_kp"
    scale: PositiveFloat = 0.25
    clip: PositiveFloat = 5.0


class RobotSpec(StrictModel):
    """The robot contract. Validate it against the compiled MJCF with `ufo_core.robot.model.validate_spec`."""

    format_version: Literal[1] = FORMAT_VERSIONS["robot-spec"]
    name: str = Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$")
    description: str = ""
    mjcf: MjcfSource
    root_joint: str | None = None
    joints: list[JointSpec] = Field(min_length=1)
    pd: PdRule = PdRule()
    key_bodies: KeyBodies
    contact_bodies: list[str] = Field(min_length=1)
    undesired_contact_bodies: list[str] = []
    extended_bodies: list[ExtendedBody] = []
    joint_aliases: dict[str, str] = {}
    ankle_roll_joints: list[str] = []
    action: ActionRule = ActionRule()
    standing_height: PositiveFloat
    review_status: Literal["reviewed", "draft"] = "reviewed"
    dds_motor_order: list[str] = []
    """Joint names in the motor-index order of the robot's low-level DDS interface (Unitree's
    `LowCmd_.motor_cmd`), for `ufo deploy --target unitree`; empty for a robot without one. The deploy model
    bundle carries it to the robot's computer (`ufo_core.deploy.unitree.motor_indices`)."""

    @model_validator(mode="after")
    def _consistent_names(self) -> RobotSpec:
        names = [j.name for j in self.joints]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate joint names in joints: {dup}")
        known = set(names)
        for alias, target in self.joint_aliases.items():
            if target not in known:
                raise ValueError(f"joint_aliases['{alias}'] -> '{target}' is not one of the joints")
        for j in self.ankle_roll_joints:
            if j not in known:
                raise ValueError(f"ankle_roll_joints: '{j}' is not one of the joints")
        motors = self.dds_motor_order
        if [j for j in motors if j not in known] or len(set(motors)) != len(motors):
            raise ValueError(f"dds_motor_order: {motors} must name joints of the spec, each once")
        ext = [e.name for e in self.extended_bodies]
        if len(set(ext)) != len(ext):
            raise ValueError("duplicate extended body names")
        return self

    # ------------------------------------------------------------------ derived quantities
    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def kp(self) -> np.ndarray:
        w = self.pd.omega
        return np.array([j.kp if j.kp is not None else j.armature * w * w for j in self.joints])

    @property
    def kd(self) -> np.ndarray:
        w, zeta = self.pd.omega, self.pd.damping_ratio
        return np.array([j.kd if j.kd is not None else 2.0 * zeta * j.armature * w for j in self.joints])

    @property
    def effort_limit(self) -> np.ndarray:
        return np.array([j.effort_limit for j in self.joints])

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.array([j.velocity_limit for j in self.joints])

    @property
    def default_pos(self) -> np.ndarray:
        return np.array([j.default_pos for j in self.joints])

    @property
    def action_scale(self) -> np.ndarray:
        """Radians of joint target per unit of (clipped) action, per joint."""
        if self.action.rule == "constant":
            return np.full(self.num_joints, self.action.scale)
        return self.action.scale * self.effort_limit / self.kp

    def canonical_joint_name(self, name: str) -> str | None:
        """Map a name used by a motion file to a joint of this spec (`ufo_core.joint_names`). None if nothing
        matches."""
        return canonical_joint_name(name, self.joint_names, self.joint_aliases)

    def extended(self, name: str) -> ExtendedBody | None:
        return next((e for e in self.extended_bodies if e.name == name), None)


def field_error(message: str, field: str, spec: RobotSpec) -> ConfigError:
    return ConfigError(message, field=field, source=f"robot spec '{spec.name}'")
