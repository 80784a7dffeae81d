"""Writing the deploy model bundle (`ufo_core.deploy.robot_model`) from the robot spec an export's contract
names. This is the one deploy module that needs the full ufo install (the robot registry and its plugins, which
import torch): run it on a development machine and copy the bundle to the robot beside the export.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from ufo_core.deploy.contract import Contract, check_contract


def write_deploy_model(contract: Contract, out: str | Path) -> Path:
    """Build the training simulation model of the contract's robot (checked against the contract) at the
    contract's physics rate and with its collider style (`control.colliders`: the policy's training contact
    model), and save it with the standing pose, the extended bodies and the collider style to the `.npz`
    bundle `out`."""
    from ufo_core.registry import get_registry
    from ufo_core.robot.model import RobotModel
    from ufo_core.sim.model_builder import build_sim_model

    robot = RobotModel.load(get_registry().robot(contract.robot.name))
    check_contract(contract, robot.spec, control_hz=contract.control.control_hz)
    # "clamped" PD actuators: the sim robot (`ufo_core.deploy.sim_robot`) drives them through their gain and
    # bias parameters (damping, a low-level command's own PD), which the "dc-motor" ones do not have
    model = build_sim_model(robot, physics_hz=contract.control.physics_hz, colliders=contract.control.colliders,
                            actuator="clamped").model
    indexed = RobotModel(spec=robot.spec, model=model, mjcf_path=robot.mjcf_path)
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    ext = robot.spec.extended_bodies
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("wb") as f:  # an explicit handle: np.savez would append .npz to another suffix
        np.savez(f, mjb=buffer, mujoco_version=np.array(mujoco.__version__), default_qpos=indexed.default_qpos(),
                 colliders=np.array(contract.control.colliders), joint_limits=indexed.joint_limits,
                 ext_names=np.array([e.name for e in ext], dtype=str),
                 ext_parents=np.array([e.parent for e in ext], dtype=str),
                 ext_offsets=np.array([e.offset for e in ext], dtype=np.float64).reshape(-1, 3),
                 robot_name=np.array(robot.spec.name), action_clip=np.array(float(robot.spec.action.clip)),
                 action_scale=np.asarray(robot.spec.action_scale, dtype=np.float64),
                 motor_order=np.array(list(robot.spec.dds_motor_order), dtype=str))
    return out
