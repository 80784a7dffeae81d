"""Compile a RobotSpec's MJCF and check the spec against it.

`RobotModel` is the one place that maps spec names (joints, key bodies, extended bodies) to MuJoCo indices;
everything downstream (forward kinematics, the environment, metrics) works with its index arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from ufo_core.errors import ConfigError
from ufo_core.robot.spec import RobotSpec, field_error

#: Tolerance when comparing spec limits to MJCF ranges (radians / metres).
LIMIT_TOLERANCE = 1e-6


def compile_mjcf(path: Path) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ConfigError(f"MuJoCo could not compile the MJCF: {exc}", field="mjcf", source=path) from None


@dataclass(frozen=True)
class RobotModel:
    """A validated (spec, compiled model) pair with name→index maps."""

    spec: RobotSpec
    model: mujoco.MjModel
    mjcf_path: Path

    @classmethod
    def load(cls, spec: RobotSpec, *, model: mujoco.MjModel | None = None) -> RobotModel:
        """Resolve and compile the spec's MJCF (or take a given model, e.g. a simplified one) and validate."""
        path = spec.mjcf.resolve(spec.name)
        robot = cls(spec=spec, model=model if model is not None else compile_mjcf(path), mjcf_path=path)
        robot.validate()
        return robot

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every name in the spec against the model; errors name the spec field."""
        m, spec = self.model, self.spec
        free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise field_error(f"the model must have exactly one free joint (the floating base), found {len(free)}",
                              "mjcf", spec)
        if spec.root_joint is not None and m.joint(free[0]).name != spec.root_joint:
            raise field_error(f"free joint is '{m.joint(free[0]).name}', not '{spec.root_joint}'", "root_joint", spec)
        hinge_like = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        for i, joint in enumerate(spec.joints):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint.name)
            if jid < 0:
                raise field_error(f"joint '{joint.name}' is not in the MJCF ({self.mjcf_path.name}); model joints: "
                                  f"{self.model_joint_names}", f"joints[{i}].name", spec)
            if int(m.jnt_type[jid]) not in hinge_like:
                raise field_error(f"joint '{joint.name}' is not a hinge or slide joint", f"joints[{i}].name", spec)
            lo, hi = self.joint_limits[i]
            if m.jnt_limited[jid]:
                mlo, mhi = m.jnt_range[jid]
                if lo < mlo - LIMIT_TOLERANCE or hi > mhi + LIMIT_TOLERANCE:
                    raise field_error(f"limits [{lo}, {hi}] exceed the MJCF range [{mlo}, {mhi}]",
                                      f"joints[{i}].lower/upper", spec)
            if not lo - LIMIT_TOLERANCE <= joint.default_pos <= hi + LIMIT_TOLERANCE:
                raise field_error(f"default_pos {joint.default_pos} outside [{lo}, {hi}]",
                                  f"joints[{i}].default_pos", spec)
        model_bodies = set(self.model_body_names)
        for ext in spec.extended_bodies:
            if ext.name in model_bodies:
                raise field_error(f"'{ext.name}' is already a body of the MJCF", "extended_bodies", spec)
            if ext.parent not in model_bodies:
                raise field_error(f"parent '{ext.parent}' of '{ext.name}' is not a body of the MJCF",
                                  "extended_bodies", spec)
        known = model_bodies | {e.name for e in spec.extended_bodies}
        for role, name in spec.key_bodies.by_role().items():
            if name not in known:
                raise field_error(f"body '{name}' is neither an MJCF body nor an extended body",
                                  f"key_bodies.{role}", spec)
        for fld in ("contact_bodies", "undesired_contact_bodies"):
            for name in getattr(spec, fld):
                if name not in model_bodies:
                    raise field_error(f"body '{name}' is not a body of the MJCF", fld, spec)
        free_body = m.body(m.jnt_bodyid[free[0]]).name
        if spec.key_bodies.root != free_body:
            raise field_error(f"root must be the free joint's body '{free_body}'", "key_bodies.root", spec)

    # ------------------------------------------------------------------ name maps
    @cached_property
    def model_joint_names(self) -> list[str]:
        return [self.model.joint(j).name for j in range(self.model.njnt)]

    @cached_property
    def model_body_names(self) -> list[str]:
        """MJCF bodies without the world body, in model order (the free body first)."""
        return [self.model.body(b).name for b in range(1, self.model.nbody)]

    @cached_property
    def body_names(self) -> list[str]:
        """Model bodies followed by extended bodies: the body order of every per-body array in ufo."""
        return self.model_body_names + [e.name for e in self.spec.extended_bodies]

    def body_index(self, name: str) -> int:
        """Index of a (model or extended) body in `body_names`."""
        try:
            return self.body_names.index(name)
        except ValueError:
            raise ConfigError(f"unknown body '{name}'; bodies: {self.body_names}") from None

    @cached_property
    def free_joint_id(self) -> int:
        return next(j for j in range(self.model.njnt) if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)

    @cached_property
    def joint_ids(self) -> np.ndarray:
        m = self.model
        return np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name) for j in self.spec.joints])

    @cached_property
    def qpos_addr(self) -> np.ndarray:
        """qpos index of each control joint, in control order."""
        return self.model.jnt_qposadr[self.joint_ids].copy()

    @cached_property
    def dof_addr(self) -> np.ndarray:
        return self.model.jnt_dofadr[self.joint_ids].copy()

    @cached_property
    def joint_limits(self) -> np.ndarray:
        """(n, 2) lower/upper per control joint: spec value, else the MJCF range, else ±π."""
        out = np.empty((self.spec.num_joints, 2))
        for i, joint in enumerate(self.spec.joints):
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint.name)
            mlo, mhi = self.model.jnt_range[jid] if jid >= 0 and self.model.jnt_limited[jid] else (-np.pi, np.pi)
            out[i] = (mlo if joint.lower is None else joint.lower, mhi if joint.upper is None else joint.upper)
        return out

    @property
    def control_order_matches_model(self) -> bool:
        """True when control joints are the model's hinge joints in qpos order (CSV files rely on that)."""
        return bool(np.all(np.diff(self.qpos_addr) > 0)) and len(self.qpos_addr) == self.model.nq - 7

    def default_qpos(self) -> np.ndarray:
        """qpos with the root at standing height, upright, and the control joints at their defaults."""
        qpos = self.model.qpos0.copy()
        qpos[:3] = (0.0, 0.0, self.spec.standing_height)
        qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[self.qpos_addr] = self.spec.default_pos
        return qpos
