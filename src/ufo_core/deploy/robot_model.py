"""The robot's MuJoCo model as the deploy runtime uses it: the simulated robot's physics, the forward
kinematics that turn a robot-space frame into the encoder's body observations, and the joint limits the
safety filter enforces.

The file is an `.npz` bundle written by `ufo_core.deploy.prepare` from the robot spec the contract names, so
that a robot's computer loads it with numpy and MuJoCo alone: the compiled training simulation model (`mjb`:
the same PD actuators, armature, friction, solver and colliders as training), the collider style it was built
with (the contract's `control.colliders`, checked on load: a bundle of another style would simulate a contact
model the policy never saw), the standing pose, the joint limits, and the extended bodies (parent and offset)
that the contract's body list names. It also records the robot spec's action rule (`action_clip`,
`action_scale`), name and low-level motor order (`motor_order`, the spec's `dds_motor_order`, which the
`unitree` backend maps joints by), so that every node checks the export's contract against the robot when it loads the
bundle (`check_contract`): the gains and effort limits against the compiled PD actuators, the default pose
against the bundle's, the action rule against the spec's. An export whose contract says other gains, another
clip or another robot is refused there, on the robot's computer, without the robot spec.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ufo_core.deploy.contract import Contract, ContractError, check_contract
from ufo_core.deploy.observation import quat_rotate_inverse

ACTUATOR_PREFIX = "pd_"
BUNDLE_KEYS = ("mjb", "mujoco_version", "colliders", "default_qpos", "joint_limits", "ext_names", "ext_parents",
               "ext_offsets", "robot_name", "action_clip", "action_scale", "motor_order")


@dataclass(frozen=True)
class _ActionRule:
    clip: float


@dataclass(frozen=True)
class BundleRobot:
    """The robot as the bundle knows it (`contract.RobotLike`): what an export's contract is checked against."""

    name: str
    action: _ActionRule
    joint_names: tuple[str, ...]
    kp: np.ndarray
    kd: np.ndarray
    default_pos: np.ndarray
    effort_limit: np.ndarray
    action_scale: np.ndarray


class DeployModel:
    """A deploy model bundle with the contract's joints, actuators and bodies mapped to MuJoCo indices."""

    def __init__(self, path: str | Path, contract: Contract):
        self.path, self.contract = Path(path), contract
        fix = "write it again with `ufo deploy --write-model` on a machine with this MuJoCo version"
        try:
            with np.load(self.path, allow_pickle=False) as bundle:
                missing = [k for k in BUNDLE_KEYS if k not in bundle.files]
                if "mjb" in bundle.files and missing:
                    what = "its collider style" if "colliders" in missing else ", ".join(missing)
                    raise ContractError(f"{self.path}: a deploy model bundle written by an older ufo (it does not "
                                        f"record {what}); {fix}")
                data = {k: bundle[k] for k in BUNDLE_KEYS}
            self.model = mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": data["mjb"].tobytes()})
        except ContractError:
            raise
        except Exception as exc:  # a missing or corrupt file, or MuJoCo's untyped error for another version
            raise ContractError(f"{self.path}: not a loadable deploy model bundle ({exc}); {fix}") from None
        colliders = str(data["colliders"])
        if colliders != contract.control.colliders:
            raise ContractError(f"{self.path}: the deploy model has '{colliders}' colliders, the policy was trained "
                                f"with '{contract.control.colliders}' ones (the contract's control.colliders); "
                                f"write it again from this export with `ufo deploy --write-model`")
        m = self.model
        if not np.isclose(m.opt.timestep * contract.control.physics_hz, 1.0, rtol=1e-6):
            raise ContractError(f"{self.path}: the deploy model steps at {1 / m.opt.timestep:g} Hz, the policy was "
                                f"trained at {contract.control.physics_hz:g} Hz (the contract's control.physics_hz); "
                                "write it again from this export with `ufo deploy --write-model`")
        joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in contract.robot.joint_names]
        actuators = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, ACTUATOR_PREFIX + j)
                     for j in contract.robot.joint_names]
        missing = [j for j, a, b in zip(contract.robot.joint_names, joints, actuators, strict=True) if a < 0 or b < 0]
        if missing or data["default_qpos"].shape != (m.nq,):
            raise ContractError(f"{self.path}: not the model of this contract's robot (missing joints or PD "
                                f"actuators {missing}); {fix}")
        self.qpos_addr, self.dof_addr = m.jnt_qposadr[joints], m.jnt_dofadr[joints]
        self.actuators = np.asarray(actuators)
        self.joint_limits = data["joint_limits"].astype(np.float64)  # (n, 2): the spec's, else the MJCF's
        self.default_qpos = data["default_qpos"].astype(np.float64)
        self.motor_order = tuple(str(j) for j in data["motor_order"])  # the spec's dds_motor_order
        extended = {str(name): (str(parent), offset) for name, parent, offset
                    in zip(data["ext_names"], data["ext_parents"], data["ext_offsets"], strict=True)}
        self.bodies: list[tuple[int, np.ndarray | None]] = []  # (body id, offset in it for an extended body)
        for name in contract.observations.bodies:
            parent, offset = extended.get(name, (name, None))
            body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, parent)
            if body < 0:
                raise ContractError(f"{self.path}: body '{name}' of the contract is not in the model; {fix}")
            self.bodies.append((body, None if offset is None else np.asarray(offset, dtype=np.float64)))
        self._data = mujoco.MjData(m)
        a = self.actuators
        self.robot = BundleRobot(
            name=str(data["robot_name"]), action=_ActionRule(float(data["action_clip"])),
            joint_names=tuple(contract.robot.joint_names), kp=m.actuator_gainprm[a, 0].copy(),
            kd=-m.actuator_biasprm[a, 2].copy(), default_pos=self.default_qpos[self.qpos_addr].copy(),
            effort_limit=m.actuator_forcerange[a, 1].copy(), action_scale=data["action_scale"].astype(np.float64))
        check_contract(contract, self.robot, source=f"the export's contract (checked against {self.path})")

    @property
    def standing_height(self) -> float:
        """The robot spec's standing height (m): the bundle's default pose has the root there. Motion files
        are checked against it as training checks them (a clip in centimetres, or of another robot)."""
        return float(self.default_qpos[2])

    def body_arrays(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World-frame (pos, quat, linear velocity at the point, angular velocity) of the contract's bodies
        from `data` after a velocity-stage forward pass, as the training backend reads them."""
        pos, quat, lin, ang = [], [], [], []
        for body, offset in self.bodies:
            w = data.cvel[body, :3]
            com = data.subtree_com[self.model.body_rootid[body]]
            v_origin = data.cvel[body, 3:] + np.cross(w, data.xpos[body] - com)
            arm = np.zeros(3) if offset is None else data.xmat[body].reshape(3, 3) @ offset
            pos.append(data.xpos[body] + arm)
            quat.append(data.xquat[body])
            lin.append(v_origin + np.cross(w, arm))  # a point rigidly attached to the body
            ang.append(w)
        return np.array(pos), np.array(quat), np.array(lin), np.array(ang)

    def frame_bodies(self, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray,
                     root_lin_vel: np.ndarray, root_ang_vel: np.ndarray, joint_vel: np.ndarray):
        """Body arrays of a robot-space frame (root pose and velocities in the world frame, joints in contract
        order) by forward kinematics."""
        d = self._data
        d.qpos[:] = self.default_qpos
        d.qvel[:] = 0.0
        d.qpos[:3], d.qpos[3:7], d.qpos[self.qpos_addr] = root_pos, root_quat, joint_pos
        d.qvel[:3], d.qvel[3:6] = root_lin_vel, quat_rotate_inverse(np.asarray(root_quat), np.asarray(root_ang_vel))
        d.qvel[self.dof_addr] = joint_vel
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_comVel(self.model, d)
        return self.body_arrays(d)
