"""The deploy contract of an export: everything a runtime must match to feed the exported policy its
observations and turn its actions into joint targets, and what it must refuse.

`ufo export` writes the contract as `contract.json` beside the networks and into each ONNX file's metadata;
`load_export` (`ufo_core.deploy.onnx_policy`) reads it back and checks it with `check_contract` against the
robot it is about to drive. A mismatch there (joint order, gains, action scale, control rate, observation
widths) is the classic silent sim-to-real failure, so every difference is an error naming the field, both
values and the fix.

The schema is plain frozen dataclasses parsed from JSON with their own validation rather than pydantic
models: the deploy runtime depends on numpy and ONNX Runtime only. The exporter builds these same classes, so
writer and reader cannot drift apart, and `Contract.__post_init__` validates on both sides.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ufo_core.errors import UfoError
from ufo_core.formats import FORMAT_VERSIONS
from ufo_core.joint_names import canonical_joint_name

FORMAT = "export"
CONTRACT_FILE = "contract.json"
METADATA_KEY = "ufo_contract"  # ONNX metadata_props / safetensors metadata key holding the contract JSON
LATENT_INPUT = "z"  # the policy's latent input and the encoder's output
ACTION_OUTPUT = "action"
GEOMETRIES = ("sphere", "free")  # sphere: every z has norm √dim (FB; TeCH by default); free: unconstrained
#: Collider styles of the training simulation model (`EnvConfig.colliders`, `ufo_core.robot.simplify.ColliderStyle`;
#: docs/environment.md): a deploy model bundle and the sim robot must simulate the style the policy was trained on.
COLLIDERS = ("fitted", "capsules")
#: Tolerances of float comparisons against a robot (values may pass through float32 tools on the way).
RTOL, ATOL = 1e-6, 1e-9

#: Observation terms a runtime must compute, and their width per frame for n joints and b bodies. Per-joint
#: terms follow the contract's joint order; body terms follow `Observations.bodies`; docs/deploy.md defines each.
TERM_SIZES: dict[str, Callable[[int, int], int]] = {
    "dof_pos": lambda n, b: n,  # q − default_pos (rad)
    "dof_vel": lambda n, b: n,  # q̇ (rad/s)
    "actions": lambda n, b: n,  # the processed action clip·clamp(a, −1, 1) of the previous control step
    "projected_gravity": lambda n, b: 3,  # unit gravity direction in the root frame
    "base_ang_vel": lambda n, b: 3,  # root angular velocity in the root frame (rad/s)
    "root_height": lambda n, b: 1,  # root z (m)
    "body_pos": lambda n, b: 3 * (b - 1),  # bodies but the root, relative to the root, heading frame (m)
    "body_axes": lambda n, b: 6 * b,  # per body its x then z axis, heading frame
    "body_lin_vel": lambda n, b: 3 * b,  # heading frame (m/s)
    "body_ang_vel": lambda n, b: 3 * b,  # heading frame (rad/s)
}


class ContractError(UfoError):
    """An export's contract is unreadable, from another format version, inconsistent, or does not match the
    robot or runtime settings it is loaded for."""


# ---------------------------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class RobotContract:
    """The robot the policy was trained for. The joint order is the control order: the action's and every
    per-joint observation term's."""

    name: str
    joint_names: tuple[str, ...]
    kp: tuple[float, ...]  # PD stiffness (N·m/rad)
    kd: tuple[float, ...]  # PD damping (N·m·s/rad)
    default_pos: tuple[float, ...]  # q_default (rad)
    effort_limit: tuple[float, ...]  # PD torques are clamped to ± this (N·m)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def canonical_joint_name(self, name: str) -> str | None:
        """The joint a motion file's name means, matched as training matches it (the spec's aliases are not in
        the contract, so a file must use the robot's names, in any case, with or without `_joint`)."""
        return canonical_joint_name(name, self.joint_names)


@dataclass(frozen=True)
class ActionContract:
    """The policy output a ∈ [−1, 1] becomes ã = clip·clamp(a, −1, 1), observed as the next `last_action`,
    and the PD target q* = default_pos + scale ⊙ ã."""

    clip: float
    scale: tuple[float, ...]  # rad of target per unit of ã, per joint


@dataclass(frozen=True)
class Segment:
    """A run of values inside an observation key: `frames` frames (newest first, frame-major) of `size`
    values of `term`, each multiplied by `scale`."""

    term: str
    size: int
    frames: int = 1
    scale: float = 1.0


@dataclass(frozen=True)
class ObservationKey:
    dim: int
    segments: tuple[Segment, ...]


@dataclass(frozen=True)
class Observations:
    """The layout of every observation key. History frames hold the previous control steps' terms (t−1 first);
    the privileged state's bodies are in `bodies` order, root first."""

    keys: dict[str, ObservationKey]
    history_length: int
    bodies: tuple[str, ...]


@dataclass(frozen=True)
class Control:
    control_hz: float  # policy steps per second; targets are held in between
    physics_hz: float  # the simulation rate it was trained at (the PD loop's rate in simulation)
    colliders: str  # the training model's collider style, one of COLLIDERS (the deploy model is built with it)


@dataclass(frozen=True)
class Latent:
    dim: int
    geometry: str  # one of GEOMETRIES


@dataclass(frozen=True)
class Port:
    """A named ONNX input or output of shape (batch, dim), float32."""

    name: str
    dim: int


@dataclass(frozen=True)
class Network:
    file: str  # ONNX file name inside the export folder
    inputs: tuple[Port, ...]  # in the ONNX graph's input order
    output: Port


@dataclass(frozen=True)
class Source:
    """Where the networks come from, for the record (never checked)."""

    algo: str
    checkpoint: str
    env_steps: int


@dataclass(frozen=True)
class Contract:
    format: str
    format_version: int
    ufo_version: str
    robot: RobotContract
    action: ActionContract
    control: Control
    observations: Observations
    latent: Latent
    policy: Network  # observation keys and z → action
    encoder: Network | None  # observation keys of a state → its z (B for FB, φ for TeCH), as `infer_goal`
    onnx_opset: int
    source: Source

    def __post_init__(self) -> None:
        problems = _inconsistencies(self)
        if problems:
            raise ContractError("inconsistent export contract: " + "; ".join(problems))

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self, *, indent: int | None = 2) -> str:
        """Canonical JSON (sorted keys; compact when `indent` is None), strict: no NaN or infinity."""
        separators = None if indent is not None else (",", ":")
        return json.dumps(self.to_dict(), indent=indent, sort_keys=True, allow_nan=False, separators=separators)

    @classmethod
    def from_dict(cls, data: Any, *, source: str | Path) -> Contract:
        """Parse and validate plain JSON data. The format and version are checked first, so a contract from a
        newer ufo is refused as such rather than for the fields it added."""
        if not isinstance(data, dict):
            raise ContractError(f"{source}: not an export contract (a JSON object expected, found "
                                f"{type(data).__name__})")
        _check_version(data, source)
        try:
            return _build(cls, data, "")
        except ContractError as exc:
            raise ContractError(f"{source}: {exc}") from None

    @classmethod
    def from_json(cls, text: str, *, source: str | Path) -> Contract:
        def refuse(token: str) -> None:
            raise ContractError(f"{source}: invalid number {token} in the contract")

        try:
            data = json.loads(text, parse_constant=refuse)
        except json.JSONDecodeError as exc:
            raise ContractError(f"{source}: not valid JSON ({exc}); the export is corrupt: re-run `ufo export`") \
                from None
        return cls.from_dict(data, source=source)

    @classmethod
    def read(cls, path: str | Path) -> Contract:
        path = Path(path)
        if not path.is_file():
            raise ContractError(f"{path}: no such file; an export folder holds {CONTRACT_FILE} beside its ONNX "
                                "files (write one with `ufo export RUN`)")
        return cls.from_json(path.read_text(), source=path)

    # ------------------------------------------------------------------ the action rule
    def joint_targets(self, action: np.ndarray) -> np.ndarray:
        """PD joint targets q* (…, n) for policy outputs a (…, n): default_pos + scale ⊙ clip·clamp(a, −1, 1)."""
        processed = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.action.clip
        return np.asarray(self.robot.default_pos) + np.asarray(self.action.scale) * processed


def _check_version(data: dict[str, Any], source: str | Path) -> None:
    kind, version, writer = data.get("format"), data.get("format_version"), data.get("ufo_version", "unknown")
    if kind != FORMAT:
        raise ContractError(f"{source}: not a ufo export contract (format={kind!r}, expected {FORMAT!r})")
    current = FORMAT_VERSIONS[FORMAT]
    if not isinstance(version, int) or isinstance(version, bool):
        raise ContractError(f"{source}: format_version {version!r} is not an integer; the export is corrupt: "
                            "re-run `ufo export`")
    if version > current:
        raise ContractError(f"{source}: export format version {version} (written by ufo {writer}) is newer than "
                            f"this ufo reads ({current}): upgrade ufo on this machine to the version that wrote it")
    if version < current:
        raise ContractError(f"{source}: export format version {version} (written by ufo {writer}) is older than "
                            f"this ufo reads ({current}): re-export the run with this ufo (`ufo export RUN`)")


def _build(tp: Any, value: Any, where: str) -> Any:
    """`value` (parsed JSON) as type `tp` (the schema's annotations): dataclasses from objects with exactly
    their fields, tuples from lists, strict scalars (no bool for a number, finite floats)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    name = where or "contract"
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        (inner,) = (a for a in args if a is not type(None))
        return _build(inner, value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ContractError(f"field '{name}': expected an object, found {value!r}")
        hints = typing.get_type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise ContractError(f"field '{name}': unknown fields {unknown}")
        kwargs = {}
        for key, field in fields.items():
            sub = f"{where}.{key}" if where else key
            if key in value:
                kwargs[key] = _build(hints[key], value[key], sub)
            elif field.default is dataclasses.MISSING:
                raise ContractError(f"field '{sub}' is missing")
        return tp(**kwargs)
    if origin is tuple:
        if not isinstance(value, list):
            raise ContractError(f"field '{name}': expected a list, found {value!r}")
        return tuple(_build(args[0], v, f"{name}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ContractError(f"field '{name}': expected an object, found {value!r}")
        return {k: _build(args[1], v, f"{name}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ContractError(f"field '{name}': expected a finite number, found {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ContractError(f"field '{name}': expected an integer, found {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ContractError(f"field '{name}': expected a string, found {value!r}")
        return value
    raise TypeError(f"contract schema type {tp!r} of '{name}' has no parser")  # a schema bug, not bad input


def _inconsistencies(c: Contract) -> list[str]:
    """What makes a contract self-contradictory: lengths that disagree, observation keys whose segments do
    not add up, terms a runtime cannot compute, network ports that disagree with the layout."""
    problems = []
    r, n = c.robot, len(c.robot.joint_names)
    if len(set(r.joint_names)) != n:
        problems.append("robot.joint_names has duplicates")
    for name, values in (("robot.kp", r.kp), ("robot.kd", r.kd), ("robot.default_pos", r.default_pos),
                         ("robot.effort_limit", r.effort_limit), ("action.scale", c.action.scale)):
        if len(values) != n:
            problems.append(f"{name} has {len(values)} values for {n} joints")
    if not (c.action.clip > 0 and c.control.control_hz > 0 and c.control.physics_hz > 0):
        problems.append("action.clip, control.control_hz and control.physics_hz must be positive")
    else:
        ratio = c.control.physics_hz / c.control.control_hz
        if round(ratio) < 1 or not math.isclose(ratio, round(ratio), rel_tol=1e-9):
            problems.append(f"control.physics_hz {c.control.physics_hz:g} is not a whole multiple (≥ 1) of "
                            f"control.control_hz {c.control.control_hz:g}: the runtime steps the physics a whole "
                            "number of times per policy step")
    for name, values, low in (("robot.kp", r.kp, 0.0), ("robot.kd", r.kd, 0.0), ("robot.effort_limit", r.effort_limit,
                                                                                  0.0)):
        bad = [i for i, v in enumerate(values) if not (math.isfinite(v) and v >= low)]
        if bad:
            problems.append(f"{name}: joint #{bad[0]} has {values[bad[0]]!r}; gains and effort limits are finite "
                            "and not negative")
    if c.control.colliders not in COLLIDERS:
        problems.append(f"control.colliders {c.control.colliders!r} is not one of {COLLIDERS} (the collider styles "
                        "of the training model, EnvConfig.colliders): re-export the run with `ufo export RUN`")
    if c.latent.geometry not in GEOMETRIES:
        problems.append(f"latent.geometry {c.latent.geometry!r} is not one of {GEOMETRIES}")
    bodies = len(c.observations.bodies)
    for key, layout in c.observations.keys.items():
        for s in layout.segments:
            if s.term not in TERM_SIZES:
                problems.append(f"observations.keys.{key}: unknown term {s.term!r} (known: {sorted(TERM_SIZES)})")
            elif s.size != TERM_SIZES[s.term](n, bodies) or s.frames < 1:
                problems.append(f"observations.keys.{key}: term {s.term} has size {s.size} × {s.frames} frames, "
                                f"expected size {TERM_SIZES[s.term](n, bodies)} for {n} joints and {bodies} bodies")
        width = sum(s.size * s.frames for s in layout.segments)
        if width != layout.dim:
            problems.append(f"observations.keys.{key}: dim {layout.dim} but its segments add up to {width}")
    networks = [("policy", c.policy, ACTION_OUTPUT, len(c.action.scale))]
    if c.encoder is not None:
        networks.append(("encoder", c.encoder, LATENT_INPUT, c.latent.dim))
    for role, net, output, width in networks:
        if (net.output.name, net.output.dim) != (output, width):
            problems.append(f"{role}.output is {net.output.name}[{net.output.dim}], expected {output}[{width}]")
        names = [p.name for p in net.inputs]
        if len(set(names)) != len(names):
            problems.append(f"{role}.inputs has duplicate names {names}")
        for p in net.inputs:
            if p.name == LATENT_INPUT and role == "policy":
                expected = c.latent.dim
            elif p.name in c.observations.keys:
                expected = c.observations.keys[p.name].dim
            else:
                problems.append(f"{role}.inputs: '{p.name}' is neither an observation key nor the latent")
                continue
            if p.dim != expected:
                problems.append(f"{role}.inputs.{p.name} has width {p.dim}, expected {expected}")
    if LATENT_INPUT not in [p.name for p in c.policy.inputs]:
        problems.append(f"policy.inputs has no latent input '{LATENT_INPUT}'")
    return problems


# ---------------------------------------------------------------------------------------------- the robot


class _ActionRule(Protocol):
    clip: float


class RobotLike(Protocol):
    """What `check_contract` reads of a robot: `ufo_core.robot.spec.RobotSpec` has it all, and a runtime may
    pass any object with these attributes (per-joint arrays in control order)."""

    name: str
    action: _ActionRule

    @property
    def joint_names(self) -> Sequence[str]: ...

    @property
    def kp(self) -> np.ndarray: ...

    @property
    def kd(self) -> np.ndarray: ...

    @property
    def default_pos(self) -> np.ndarray: ...

    @property
    def effort_limit(self) -> np.ndarray: ...

    @property
    def action_scale(self) -> np.ndarray: ...


def describe_robot(robot: RobotLike) -> tuple[RobotContract, ActionContract]:
    """The robot and action sections of a contract for `robot`: what the exporter writes and what a loader
    compares the export against."""
    return (RobotContract(name=robot.name, joint_names=tuple(robot.joint_names), kp=_floats(robot.kp),
                          kd=_floats(robot.kd), default_pos=_floats(robot.default_pos),
                          effort_limit=_floats(robot.effort_limit)),
            ActionContract(clip=float(robot.action.clip), scale=_floats(robot.action_scale)))


def _floats(values: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(values, dtype=np.float64))


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=RTOL, abs_tol=ATOL)


def check_contract(contract: Contract, robot: RobotLike, *, control_hz: float | None = None,
                   obs_dims: Mapping[str, int] | None = None, source: str | Path = "the export") -> None:
    """Refuse to deploy `contract` on `robot` (and, when given, at `control_hz` with observations of widths
    `obs_dims`) if anything the policy depends on differs. Every difference is reported at once."""
    mine_robot, mine_action = describe_robot(robot)
    theirs = contract.robot
    problems = []
    if theirs.name != mine_robot.name:
        problems.append(f"robot.name: the export is for robot '{theirs.name}', this robot is '{mine_robot.name}'")
    problems += _joint_order(theirs.joint_names, mine_robot.joint_names)
    if theirs.joint_names == mine_robot.joint_names:
        names = theirs.joint_names
        for field in ("kp", "kd", "default_pos", "effort_limit"):
            problems += _per_joint(f"robot.{field}", names, getattr(theirs, field), getattr(mine_robot, field))
        problems += _per_joint("action.scale", names, contract.action.scale, mine_action.scale)
    if not _close(contract.action.clip, mine_action.clip):
        problems.append(f"action.clip: export {contract.action.clip}, robot {mine_action.clip}")
    if control_hz is not None and not _close(contract.control.control_hz, control_hz):
        problems.append(f"control.control_hz: the policy was trained at {contract.control.control_hz} Hz, the "
                        f"runtime is set to {control_hz} Hz")
    if obs_dims is not None:
        inputs = [*contract.policy.inputs, *(contract.encoder.inputs if contract.encoder else ())]
        for port in inputs:
            if port.name == LATENT_INPUT:
                continue
            have = obs_dims.get(port.name)
            if have != port.dim:
                problems.append(f"observation '{port.name}': the networks take width {port.dim}, the runtime "
                                f"produces {'none' if have is None else have}")
    if problems:
        raise ContractError(
            f"{source} does not match robot '{mine_robot.name}':\n  - " + "\n  - ".join(problems) + "\n"
            "Fix: deploy with the robot spec and runtime settings the run was trained with (the export's values "
            "are in its contract.json), or train and export a policy for this robot.")


def _joint_order(theirs: tuple[str, ...], mine: tuple[str, ...]) -> list[str]:
    if theirs == mine:
        return []
    if len(theirs) != len(mine):
        missing, extra = sorted(set(theirs) - set(mine)), sorted(set(mine) - set(theirs))
        return [f"robot.joint_names: the export has {len(theirs)} joints, the robot {len(mine)} (only in the "
                f"export: {missing}; only on the robot: {extra})"]
    if set(theirs) != set(mine):
        return [f"robot.joint_names: only in the export: {sorted(set(theirs) - set(mine))}; only on the robot: "
                f"{sorted(set(mine) - set(theirs))}"]
    i = next(i for i, (a, b) in enumerate(zip(theirs, mine, strict=True)) if a != b)
    return [f"robot.joint_names: same joints in another order, first at index {i}: export '{theirs[i]}', robot "
            f"'{mine[i]}'. The action and observation indices follow the export's order: reorder the robot's "
            "joints to it"]


def _per_joint(field: str, names: tuple[str, ...], theirs: tuple[float, ...], mine: tuple[float, ...]) -> list[str]:
    bad = [i for i, (a, b) in enumerate(zip(theirs, mine, strict=True)) if not _close(a, b)]
    if not bad:
        return []
    i = bad[0]
    more = f" (and {len(bad) - 1} more joints)" if len(bad) > 1 else ""
    return [f"{field}: joint '{names[i]}' (#{i}): export {theirs[i]:.6g}, robot {mine[i]:.6g}{more}"]
