"""XML-assisted robot bring-up: summarise an MJCF and draft a RobotSpec from it.

Writing a RobotSpec by hand means reading the MJCF for joint order, limits, armature and the bodies that play
the roles ufo needs. `inspect_model` lists what the MJCF says; `draft_spec` turns it into a spec marked
`review_status: draft`, with a warning for every value that is a guess or a placeholder, so that a human only
has to review and fix, not transcribe. The draft is checked against the model before it is returned.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import yaml

from ufo_core.config import atomic_write_text
from ufo_core.errors import ConfigError
from ufo_core.robot.model import RobotModel
from ufo_core.robot.simplify import collision_geoms
from ufo_core.robot.spec import ExtendedBody, JointSpec, KeyBodies, MjcfSource, RobotSpec

#: Keyframes whose pose is taken as the default (standing) pose, by priority (case-insensitive).
DEFAULT_KEYFRAMES = ("stand", "home", "default", "init")
#: Placeholders for values an MJCF does not say; each use produces a warning.
PLACEHOLDER_EFFORT = 50.0  # N·m
PLACEHOLDER_VELOCITY = 20.0  # rad/s
#: Height of the virtual head above the torso body when the MJCF has no head or neck body (metres).
VIRTUAL_HEAD_OFFSET = 0.3

#: PD gains (kp N·m/rad, kd N·m·s/rad) for joints without armature, by the first matching name token. A
#: conservative starting point for a 20–70 kg humanoid (legs stiffer than arms, distal joints softest), to be
#: retuned; with armature in the MJCF the spec's armature rule is used instead.
GAIN_TEMPLATE: tuple[tuple[tuple[str, ...], tuple[float, float]], ...] = (
    (("ankle", "foot", "toe"), (40.0, 1.0)),
    (("hip", "knee", "thigh", "shin", "calf", "leg"), (100.0, 2.5)),
    (("waist", "torso", "trunk", "spine", "chest", "abdomen"), (150.0, 4.0)),
    (("wrist", "hand", "finger", "gripper", "palm"), (20.0, 0.5)),
    (("shoulder", "elbow", "arm"), (40.0, 1.0)),
    (("head", "neck"), (20.0, 0.5)),
)
FALLBACK_GAINS = (50.0, 1.0)

#: Name tokens for each key-body role; roles with sides need a left/right token too.
TORSO_TOKENS = ("torso", "trunk", "chest", "waist")
HEAD_TOKENS = ("head", "neck")
FOOT_TOKENS = ("foot", "ankle", "toe")
HAND_TOKENS = ("hand", "wrist", "palm", "gripper", "elbow")
UNDESIRED_CONTACT_TOKENS = ("pelvis", "hip", "shoulder", "torso", "trunk")

_HINGE = mujoco.mjtJoint.mjJNT_HINGE
_FREE = mujoco.mjtJoint.mjJNT_FREE


# ---------------------------------------------------------------------- inspection
@dataclass(frozen=True)
class JointInfo:
    name: str
    type: str
    range: tuple[float, float] | None  # None when unlimited
    armature: float
    damping: float
    actuator_force_range: tuple[float, float] | None  # the joint's actuatorfrcrange, when limited


@dataclass(frozen=True)
class BodyInfo:
    name: str
    parent: str
    mass: float


@dataclass(frozen=True)
class ActuatorInfo:
    name: str
    kind: str  # motor / position / velocity / general
    joint: str  # the joint name, or "<transmission>:<target>" for non-joint transmissions
    ctrlrange: tuple[float, float] | None
    forcerange: tuple[float, float] | None
    gear: float


@dataclass(frozen=True)
class GeomInfo:
    name: str
    body: str
    type: str
    contype: int
    conaffinity: int
    group: int
    default_class: str  # the MJCF default class the geom was declared with ("main" if none)


@dataclass(frozen=True)
class ModelSummary:
    """The compiled MJCF's joints, bodies, actuators and geoms in model order, plus element counts."""

    source: Path
    joints: list[JointInfo]
    bodies: list[BodyInfo]
    actuators: list[ActuatorInfo]
    geoms: list[GeomInfo]
    keyframes: list[str]
    counts: dict[str, int]


def inspect_model(mjcf_path: Path) -> ModelSummary:
    """What the MJCF declares, as plain data: what `ufo robot inspect` shows before a spec is drafted."""
    path, spec, model = _load(mjcf_path)
    return _summarise(path, spec, model)


def format_summary(summary: ModelSummary) -> str:
    """Plain-text tables of a ModelSummary."""

    def rng(r: tuple[float, float] | None) -> str:
        return "-" if r is None else f"[{r[0]:.4g}, {r[1]:.4g}]"

    counts = ", ".join(f"{k} {v}" for k, v in summary.counts.items())
    parts = [
        f"{summary.source}\n{counts}\nkeyframes: {', '.join(summary.keyframes) or '-'}",
        _table("joints", ("name", "type", "range", "armature", "damping", "actfrcrange"),
               [(j.name, j.type, rng(j.range), f"{j.armature:.4g}", f"{j.damping:.4g}",
                 rng(j.actuator_force_range)) for j in summary.joints]),
        _table("bodies", ("name", "parent", "mass"),
               [(b.name, b.parent, f"{b.mass:.4g}") for b in summary.bodies]),
        _table("actuators", ("name", "kind", "joint", "ctrlrange", "forcerange", "gear"),
               [(a.name, a.kind, a.joint, rng(a.ctrlrange), rng(a.forcerange), f"{a.gear:.4g}")
                for a in summary.actuators]),
        _table("geoms", ("name", "body", "type", "contype", "conaffinity", "group", "class"),
               [(g.name or f"#{i}", g.body, g.type, str(g.contype), str(g.conaffinity), str(g.group),
                 g.default_class) for i, g in enumerate(summary.geoms)]),
    ]
    return "\n\n".join(parts)


def _table(title: str, headers: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]
    lines = [f"{title} ({len(rows)})",
             "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)).rstrip()]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join(lines)


def _load(mjcf_path: Path) -> tuple[Path, mujoco.MjSpec, mujoco.MjModel]:
    path = Path(mjcf_path).expanduser().resolve()
    if not path.is_file():
        raise ConfigError("MJCF file not found", field="mjcf", source=path)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        return path, spec, spec.compile()
    except ValueError as exc:
        raise ConfigError(f"MuJoCo could not compile the MJCF: {exc}", field="mjcf", source=path) from None


def _summarise(path: Path, spec: mujoco.MjSpec, m: mujoco.MjModel) -> ModelSummary:
    joints = [JointInfo(name=m.joint(j).name, type=_enum_name(mujoco.mjtJoint(m.jnt_type[j])),
                        range=_range(m.jnt_limited[j], m.jnt_range[j]),
                        armature=float(m.dof_armature[m.jnt_dofadr[j]]),
                        damping=float(m.dof_damping[m.jnt_dofadr[j]]),
                        actuator_force_range=_range(m.jnt_actfrclimited[j], m.jnt_actfrcrange[j]))
              for j in range(m.njnt)]
    bodies = [BodyInfo(name=m.body(b).name, parent=m.body(m.body_parentid[b]).name,
                       mass=float(m.body_mass[b])) for b in range(1, m.nbody)]
    actuators = [ActuatorInfo(name=m.actuator(a).name, kind=_actuator_kind(m, a),
                              joint=_actuator_target(m, a),
                              ctrlrange=_range(m.actuator_ctrllimited[a], m.actuator_ctrlrange[a]),
                              forcerange=_range(m.actuator_forcelimited[a], m.actuator_forcerange[a]),
                              gear=float(m.actuator_gear[a, 0]))
                 for a in range(m.nu)]
    classes = {g.id: g.classname.name for g in spec.geoms}
    geoms = [GeomInfo(name=m.geom(g).name, body=m.body(m.geom_bodyid[g]).name,
                      type=_enum_name(mujoco.mjtGeom(m.geom_type[g])), contype=int(m.geom_contype[g]),
                      conaffinity=int(m.geom_conaffinity[g]), group=int(m.geom_group[g]),
                      default_class=classes.get(g, "main"))
             for g in range(m.ngeom)]
    counts = {"nq": m.nq, "nv": m.nv, "nu": m.nu, "bodies": m.nbody - 1, "joints": m.njnt, "geoms": m.ngeom,
              "collision geoms": len(collision_geoms(m)), "meshes": m.nmesh, "keyframes": m.nkey}
    keyframes = [m.key(k).name for k in range(m.nkey)]
    return ModelSummary(source=path, joints=joints, bodies=bodies, actuators=actuators, geoms=geoms,
                        keyframes=keyframes, counts=counts)


def _enum_name(value: mujoco.mjtJoint | mujoco.mjtGeom) -> str:
    return value.name.split("_", 1)[1].lower()


def _range(limited: int | bool, values: np.ndarray) -> tuple[float, float] | None:
    return (float(values[0]), float(values[1])) if limited else None


def _actuator_kind(m: mujoco.MjModel, a: int) -> str:
    """Classify by the gain/bias structure the MJCF shortcuts (motor, position, velocity) compile to."""
    none, affine = mujoco.mjtBias.mjBIAS_NONE, mujoco.mjtBias.mjBIAS_AFFINE
    fixed_gain = m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
    no_dyn = m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
    if fixed_gain and no_dyn and m.actuator_biastype[a] == none:
        return "motor"
    if fixed_gain and m.actuator_biastype[a] == affine:
        bias = m.actuator_biasprm[a]
        if bias[1] < 0:
            return "position"
        if bias[1] == 0 and bias[2] < 0:
            return "velocity"
    return "general"


def _actuator_target(m: mujoco.MjModel, a: int) -> str:
    trn = mujoco.mjtTrn(m.actuator_trntype[a])
    target = int(m.actuator_trnid[a, 0])
    if trn == mujoco.mjtTrn.mjTRN_JOINT:
        return m.joint(target).name
    obj = {mujoco.mjtTrn.mjTRN_TENDON: mujoco.mjtObj.mjOBJ_TENDON,
           mujoco.mjtTrn.mjTRN_SITE: mujoco.mjtObj.mjOBJ_SITE,
           mujoco.mjtTrn.mjTRN_BODY: mujoco.mjtObj.mjOBJ_BODY}.get(trn)
    name = mujoco.mj_id2name(m, obj, target) if obj is not None and target >= 0 else None
    return f"{trn.name.removeprefix('mjTRN_').lower()}:{name or target}"


# ---------------------------------------------------------------------- drafting
def draft_spec(mjcf_path: Path, name: str) -> tuple[RobotSpec, list[str]]:
    """Draft a RobotSpec (review_status "draft") from an MJCF, with warnings for a human to review.

    Joints: actuated hinge joints (joint transmissions) in XML order, else every hinge joint. Default pose:
    a keyframe named stand/home/default/init, else qpos0, clamped into the joint limits. Effort limit: the
    actuator's forcerange, else the joint's actuatorfrcrange, else ctrlrange × gear for motors, else a
    placeholder. Velocity limit: a placeholder. Gains: the armature rule when the MJCF has armature, else
    GAIN_TEMPLATE. Key bodies from name tokens (see `_guess_key_bodies`). Standing height: the keyframe's
    root height, else the height that puts the feet's lowest collision geometry at z = 0.
    """
    if not re.fullmatch(r"[a-z0-9][a-z0-9_\-]*", name):
        raise ConfigError(f"'{name}' is not a valid robot name (lowercase letters, digits, '_' and '-')",
                          field="name")
    path, _, m = _load(mjcf_path)
    warnings: list[str] = []
    free = [j for j in range(m.njnt) if m.jnt_type[j] == _FREE]
    if len(free) != 1:
        raise ConfigError(f"ufo needs exactly one free joint (the floating base), found {len(free)}; add "
                          "<freejoint/> to the root body of the robot", field="mjcf", source=path)
    root_joint = free[0]

    joint_ids = _control_joints(m, warnings)
    key, key_name = _default_keyframe(m, warnings)
    joints = [_joint_spec(m, j, key, warnings) for j in joint_ids]
    _warn_joints(warnings, joints, m, joint_ids)

    names = [m.body(b).name for b in range(m.nbody)]
    key_bodies, extended = _guess_key_bodies(m, int(m.jnt_bodyid[root_joint]), warnings)
    feet = list(dict.fromkeys((key_bodies.left_foot, key_bodies.right_foot)))
    undesired = [n for b, n in enumerate(names) if b > 0 and n not in feet
                 and _has_token(_tokens(n), UNDESIRED_CONTACT_TOKENS)]
    ankle_roll = [j.name for j in joints if {"ankle", "roll"} <= set(_tokens(j.name))]
    if key is not None and key[m.jnt_qposadr[root_joint] + 2] > 0:
        height = float(key[m.jnt_qposadr[root_joint] + 2])
    else:
        height = _standing_height(m, root_joint, joint_ids, joints, feet, warnings)

    spec = RobotSpec(
        name=name,
        description=f"Draft from {path.name}" + (f", default pose: keyframe '{key_name}'"
                                                  if key_name else ""),
        mjcf=MjcfSource(path=str(path)),
        root_joint=m.joint(root_joint).name,
        joints=joints,
        key_bodies=key_bodies,
        contact_bodies=feet,
        undesired_contact_bodies=undesired,
        extended_bodies=extended,
        ankle_roll_joints=ankle_roll,
        standing_height=height,
        review_status="draft",
    )
    RobotModel(spec=spec, model=m, mjcf_path=path).validate()
    return spec, warnings


def write_draft(spec: RobotSpec, warnings: list[str], out: Path) -> Path:
    """Write the draft as YAML, with the warnings as a leading comment block."""
    header = [f"# Draft RobotSpec '{spec.name}' from {spec.mjcf.path}: review every value before use."]
    if warnings:
        header.append("# Warnings:")
        for warning in warnings:
            lines = warning.splitlines() or [""]
            header += [f"#  - {lines[0]}", *(f"#    {line}" for line in lines[1:])]
    body = yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
    out = Path(out)
    atomic_write_text(out, "\n".join(header) + "\n" + body)
    return out


def _control_joints(m: mujoco.MjModel, warnings: list[str]) -> list[int]:
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == _HINGE]
    actuated = {int(m.actuator_trnid[a, 0]) for a in range(m.nu)
                if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    chosen = [j for j in hinges if j in actuated]
    if not chosen:
        why = "the MJCF has no actuators" if m.nu == 0 else "no actuator drives a hinge joint"
        warnings.append(f"{why}: all {len(hinges)} hinge joints are used as control joints")
        chosen = hinges
    if not chosen:
        raise ConfigError("the MJCF has no hinge joints to control", field="mjcf")
    passive = [m.joint(j).name for j in hinges if j not in chosen]
    if passive:
        warnings.append(f"hinge joints without an actuator are left out: {passive}")
    return chosen


def _default_keyframe(m: mujoco.MjModel, warnings: list[str]) -> tuple[np.ndarray | None, str | None]:
    by_name = {m.key(k).name.lower(): k for k in range(m.nkey)}
    for wanted in DEFAULT_KEYFRAMES:
        if wanted in by_name:
            k = by_name[wanted]
            return m.key_qpos[k].copy(), m.key(k).name
    warnings.append(f"no keyframe named {'/'.join(DEFAULT_KEYFRAMES)}: the default pose is qpos0 (clamped "
                    "into the joint limits); set joints[*].default_pos to a standing pose")
    return None, None


def _joint_limits(m: mujoco.MjModel, j: int) -> tuple[float, float]:
    """The limits RobotModel will use: the MJCF range if limited, else ±π."""
    return (float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])) if m.jnt_limited[j] else (-math.pi, math.pi)


def _joint_spec(m: mujoco.MjModel, j: int, key: np.ndarray | None, warnings: list[str]) -> JointSpec:
    name = m.joint(j).name
    lo, hi = _joint_limits(m, j)
    raw = float((m.qpos0 if key is None else key)[m.jnt_qposadr[j]])
    default = min(max(raw, lo), hi)
    if key is not None and default != raw:
        warnings.append(f"{name}: keyframe value {raw:.4g} clamped into [{lo:.4g}, {hi:.4g}]")
    armature = float(m.dof_armature[m.jnt_dofadr[j]])
    kp, kd = (None, None) if armature > 0 else _template_gains(name)
    return JointSpec(name=name, default_pos=default, effort_limit=_effort(m, j) or PLACEHOLDER_EFFORT,
                     velocity_limit=PLACEHOLDER_VELOCITY, armature=armature, kp=kp, kd=kd)


def _effort(m: mujoco.MjModel, j: int) -> float | None:
    """Torque limit from the MJCF, or None when it does not say (see draft_spec for the order)."""
    actuators = [a for a in range(m.nu)
                 if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] == j]
    candidates: list[float] = []
    for a in actuators:
        if m.actuator_forcelimited[a]:
            candidates.append(float(np.abs(m.actuator_forcerange[a]).max()))
    if m.jnt_actfrclimited[j]:
        candidates.append(float(np.abs(m.jnt_actfrcrange[j]).max()))
    for a in actuators:
        if _actuator_kind(m, a) == "motor" and m.actuator_ctrllimited[a]:
            candidates.append(float(np.abs(m.actuator_ctrlrange[a]).max() * abs(m.actuator_gear[a, 0])))
    return next((c for c in candidates if c > 0), None)


def _template_gains(joint: str) -> tuple[float, float]:
    tokens = _tokens(joint)
    return next((gains for keys, gains in GAIN_TEMPLATE if _has_token(tokens, keys)), FALLBACK_GAINS)


def _warn_joints(warnings: list[str], joints: list[JointSpec], m: mujoco.MjModel, ids: list[int]) -> None:
    """One warning per kind of placeholder, naming the joints it applies to."""
    no_effort = [s.name for s, j in zip(joints, ids, strict=True) if _effort(m, j) is None]
    if no_effort:
        warnings.append(f"effort_limit is a placeholder ({PLACEHOLDER_EFFORT} N·m) for joints without "
                        f"forcerange, actuatorfrcrange or a limited motor: {no_effort}")
    warnings.append(f"velocity_limit is a placeholder ({PLACEHOLDER_VELOCITY} rad/s) for all joints: "
                    "take it from the motor datasheet")
    templated = [f"{s.name} (kp {s.kp}, kd {s.kd})" for s in joints if s.armature == 0]
    if templated:
        warnings.append("armature is 0 in the MJCF, so kp/kd come from a per-joint-group template: "
                        + ", ".join(templated))


# ---------------------------------------------------------------------- key bodies
def _tokens(name: str) -> list[str]:
    """Lowercase name tokens, split at non-alphanumerics, digits and camelCase: "LeftFoot2" -> left foot 2."""
    return [t.lower() for t in re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", name)]


def _has_token(tokens: list[str], keywords: tuple[str, ...]) -> bool:
    """A keyword matches a whole token, or (4+ letters) a part of one, so "lfoot" still finds "foot"."""
    return any(t == k or (len(k) >= 4 and k in t) for t in tokens for k in keywords)


def _side(name: str) -> str | None:
    tokens = set(_tokens(name))
    left, right = bool(tokens & {"left", "l"}), bool(tokens & {"right", "r"})
    return "left" if left and not right else "right" if right and not left else None


def _guess_key_bodies(m: mujoco.MjModel, root: int,
                      warnings: list[str]) -> tuple[KeyBodies, list[ExtendedBody]]:
    """Key bodies from name tokens. Torso: the heaviest body named like TORSO_TOKENS (in priority order);
    head: the most distal head/neck body, else a virtual body above the torso; feet and hands: the most
    distal body per side named like FOOT_TOKENS / HAND_TOKENS. "Most distal": the one matching body with no
    matching descendant, or, when several branches match (fingers, toes), their deepest common ancestor."""
    names = {b: m.body(b).name for b in range(1, m.nbody)}
    unsided = [b for b in names if _side(names[b]) is None]
    root_name = names[root]

    torso = _first_matching(unsided, names, TORSO_TOKENS)
    if torso:
        torso_name = names[max(torso, key=lambda b: m.body_mass[b])]
    else:
        torso_name = root_name
        warnings.append(f"no body named like {'/'.join(TORSO_TOKENS)}: key_bodies.torso is the root "
                        f"'{root_name}'")

    extended: list[ExtendedBody] = []
    head = _first_matching(unsided, names, HEAD_TOKENS)
    if head:
        head_name = names[_most_distal(m, head, "head", warnings)]
    else:
        head_name = "head" if "head" not in names.values() else "head_virtual"
        offset = [0.0, 0.0, VIRTUAL_HEAD_OFFSET]
        extended.append(ExtendedBody(name=head_name, parent=torso_name, offset=offset))
        warnings.append(f"no head or neck body: key_bodies.head is an extended body '{head_name}' "
                        f"{VIRTUAL_HEAD_OFFSET} m above '{torso_name}'; adjust the offset")

    def sided(tokens: tuple[str, ...], role: str, side: str) -> str:
        found = [b for b in names if _side(names[b]) == side and _has_token(_tokens(names[b]), tokens)]
        if not found:
            warnings.append(f"no {side} body named like {'/'.join(tokens)}: key_bodies.{side}_{role} is the "
                            f"root '{root_name}'; set it by hand")
            return root_name
        return names[_most_distal(m, found, f"{side}_{role}", warnings)]

    bodies = KeyBodies(root=root_name, torso=torso_name, head=head_name,
                       left_foot=sided(FOOT_TOKENS, "foot", "left"),
                       right_foot=sided(FOOT_TOKENS, "foot", "right"),
                       left_hand=sided(HAND_TOKENS, "hand", "left"),
                       right_hand=sided(HAND_TOKENS, "hand", "right"))
    return bodies, extended


def _first_matching(bodies: list[int], names: dict[int, str], keywords: tuple[str, ...]) -> list[int]:
    """Bodies matching the first keyword (in priority order) that any body matches."""
    for keyword in keywords:
        found = [b for b in bodies if _has_token(_tokens(names[b]), (keyword,))]
        if found:
            return found
    return []


def _ancestors(m: mujoco.MjModel, b: int) -> list[int]:
    """b and its ancestors up to (excluding) the world body, nearest first."""
    chain = []
    while b > 0:
        chain.append(b)
        b = int(m.body_parentid[b])
    return chain


def _depth(m: mujoco.MjModel, b: int) -> int:
    return len(_ancestors(m, b))


def _most_distal(m: mujoco.MjModel, candidates: list[int], role: str, warnings: list[str]) -> int:
    chosen = set(candidates)
    leaves = [b for b in candidates if not any(b in _ancestors(m, c)[1:] for c in chosen)]
    if len(leaves) == 1:
        return leaves[0]
    common = set(_ancestors(m, leaves[0]))
    for leaf in leaves[1:]:
        common &= set(_ancestors(m, leaf))
    if not common:  # branches meet only at the world body
        warnings.append(f"{role}: matching bodies {[m.body(b).name for b in leaves]} are on separate trees; "
                        f"took '{m.body(leaves[0]).name}'")
        return leaves[0]
    best = max(common, key=lambda b: _depth(m, b))
    if best not in chosen:
        warnings.append(f"{role}: several branches match ({[m.body(b).name for b in leaves]}); took their "
                        f"common ancestor '{m.body(best).name}'")
    return best


# ---------------------------------------------------------------------- standing height
def _standing_height(m: mujoco.MjModel, root_joint: int, joint_ids: list[int], joints: list[JointSpec],
                     feet: list[str], warnings: list[str]) -> float:
    """Root height that puts the lowest collision geometry of the feet (and their subtrees) at z = 0 in the
    default pose; the feet's visual geometry stands in when they have no colliders."""
    data = mujoco.MjData(m)
    data.qpos[:] = m.qpos0
    adr = m.jnt_qposadr[root_joint]
    data.qpos[adr:adr + 7] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    for j, spec in zip(joint_ids, joints, strict=True):
        data.qpos[m.jnt_qposadr[j]] = spec.default_pos
    mujoco.mj_kinematics(m, data)
    feet_ids = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f) for f in feet}
    unbounded = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD)
    on_feet = [g for g in range(m.ngeom) if set(_ancestors(m, int(m.geom_bodyid[g]))) & feet_ids
               and m.geom_type[g] not in unbounded]
    colliders = collision_geoms(m)
    used = [g for g in on_feet if g in colliders] or on_feet
    lowest = min((_lowest_z(m, data, g) for g in used), default=0.0)
    if lowest >= 0:
        warnings.append(f"no geometry below the root on the feet {feet}: standing_height is a placeholder "
                        "(1.0 m)")
        return 1.0
    what = "collision geometry" if any(g in colliders for g in used) else "(visual, no colliders) geometry"
    warnings.append(f"standing_height {-lowest:.3f} m puts the feet's lowest {what} at z = 0 in the default "
                    "pose; check it")
    return float(-lowest)


def _lowest_z(m: mujoco.MjModel, data: mujoco.MjData, g: int) -> float:
    """Lowest world z of geom g (exact for primitives and meshes)."""
    z, rot, size = data.geom_xpos[g][2], data.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    up = rot[2]  # world z expressed in the geom frame
    t = mujoco.mjtGeom(m.geom_type[g])
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - abs(up[2]) * size[1] - size[0]
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return z - abs(up[2]) * size[1] - size[0] * math.sqrt(max(0.0, 1.0 - up[2] ** 2))
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return z - float(np.linalg.norm(up * size))
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = m.geom_dataid[g]
        verts = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        return z + float((verts @ up).min())
    half = size if t == mujoco.mjtGeom.mjGEOM_BOX else m.geom_aabb[g, 3:]  # others: their bounding box
    center = np.zeros(3) if t == mujoco.mjtGeom.mjGEOM_BOX else m.geom_aabb[g, :3]
    return z + float(center @ up) - float(np.abs(up) @ half)
