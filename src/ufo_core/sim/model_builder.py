"""Build the simulation model for a robot from its RobotSpec.

Both backends step this one model, so they simulate the same robot: the MJCF's own actuators are replaced
by one PD actuator per control joint (Kp, Kd from the spec; its torque limit is the `actuator` model below),
joint armature and friction come from the spec, the physics rate is set, a floor is added where the MJCF has
none, and a net contact-force sensor is attached to each body the environment watches (feet, contact and
undesired-contact bodies).

Actuator models (`actuator`). "dc-motor" (the default, the reference's: mjlab's DC-motor actuator with
saturation effort = effort limit = the spec's effort limit τ and the spec's velocity limit v_max) bounds the
PD torque by a torque–speed line: at actuator velocity v the torque lies in
[max(−τ, −τ − τ·v/v_max), min(τ, τ − τ·v/v_max)], so a hip (139 N·m, 20 rad/s) turning at 10 rad/s can push
on with at most 69.5 N·m while braking keeps the full 139 N·m. It is MuJoCo's own `dcmotor` actuator with its
on-board PD controller (input "pos"): motor constant K = 1, resistance R = v_max/τ and drive-voltage limit
V_max = v_max, whence stall torque K·V_max/R = τ and no-load speed V_max/K = v_max; the controller's voltage
(R/K)·PD + K·v cancels the back-EMF, so below the limits the torque is exactly the PD law, and the
forcerange ±τ clamps the rest. Both MuJoCo and MuJoCo-Warp evaluate it inside the step, with its velocity
derivative in the implicit integrator. "clamped" is a position actuator whose PD torque is clamped to ±τ
at any speed.

Contacts. Every robot geom gets priority 0, so that MuJoCo combines a robot-floor contact's friction as the
element-wise maximum of the two geoms' (the floor's is 1), as in the reference, whose geoms all keep
MuJoCo's defaults; Menagerie's G1 gives its foot spheres priority 1 and friction 0.6, which would make
0.6 (or a randomised draw) the feet's friction alone. Contact dimensions stay the MJCF's (3 on G1, as in
the reference). For training, mesh colliders are replaced by fitted primitives and visual
geometry is dropped (`ufo_core.robot.simplify`); the rendering model keeps the meshes. `colliders` picks
the style of the training model's colliders: "fitted" (capsules, boxes, and the MJCF's own cylinders and
spheres) or "capsules" (boxes and cylinders turned into capsules and spheres, the feet's soles into rows of
thin capsules; faster in MuJoCo-Warp, see the simplify module).

Fitted primitives are a little larger than the meshes, so neighbouring links (hip roll in the pelvis, elbow
and wrist, shoulder and torso on G1) can overlap in the default pose and would push each other with kN
forces. Every pair of robot bodies whose colliders touch in the default pose is therefore excluded from
collision (`SimModel.excluded_pairs` lists them); the reference model excludes the same G1 pairs by hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import mujoco
import numpy as np

from ufo_core.robot.model import RobotModel
from ufo_core.robot.simplify import ColliderStyle

#: Frictionloss on every control joint, as in the reference's actuator model.
JOINT_FRICTIONLOSS = 0.01
#: Solver settings of the reference (mjlab defaults): Newton, implicitfast integration.
SOLVER_ITERATIONS, LINESEARCH_ITERATIONS = 100, 50
_FORCE_NET = (2, 3, 1)  # contact sensor intprm: data = force, reduce = net force, one result
#: MuJoCo's net contact-force sensor reports the force the body exerts (world frame); ufo reports the force on it.
CONTACT_SENSOR_SIGN = -1.0
#: The PD actuator's torque limit (module docstring).
ActuatorModel = Literal["dc-motor", "clamped"]
ACTUATOR_MODELS: tuple[str, ...] = get_args(ActuatorModel)
#: DC motor constant K (N·m/A = V·s/rad) of the "dc-motor" actuators; any positive value gives the same torques.
DC_MOTOR_CONSTANT = 1.0


@dataclass(frozen=True)
class SimModel:
    """The compiled model plus what the environment needs to read it."""

    model: mujoco.MjModel
    physics_hz: float
    sensor_bodies: list[str]  # bodies with a net-contact-force sensor, in sensordata order
    contact_sensor_adr: np.ndarray  # sensordata address of each of those sensors (3 values each)
    excluded_pairs: list[tuple[str, str]]  # robot body pairs whose colliders overlap in the default pose

    def contact_slot(self, body: str) -> int:
        return self.sensor_bodies.index(body)


def watched_bodies(robot: RobotModel) -> list[str]:
    """Bodies whose contact force the environment reads: feet first, then contact and undesired bodies."""
    out: list[str] = []
    for name in [*foot_bodies(robot), *robot.spec.contact_bodies, *robot.spec.undesired_contact_bodies]:
        if name not in out:
            out.append(name)
    return out


def foot_bodies(robot: RobotModel) -> tuple[str, ...]:
    """The MJCF bodies of the spec's feet (an extended foot's parent)."""
    kb = robot.spec.key_bodies
    return tuple(robot.spec.extended(b).parent if robot.spec.extended(b) else b for b in (kb.left_foot, kb.right_foot))


def build_sim_model(robot: RobotModel, *, physics_hz: float = 200.0, for_training: bool = True,
                    colliders: ColliderStyle = "fitted", actuator: ActuatorModel = "dc-motor",
                    spec: mujoco.MjSpec | None = None) -> SimModel:
    """The simulation model of `robot` (module docstring). `colliders` applies to the training model only;
    the rendering model (`for_training=False`) keeps the MJCF's own geometry, or that of `spec` when given
    (the robot's MJCF with lighter meshes: `ufo_core.sim.video`). `actuator`: "dc-motor" or "clamped"
    (module docstring)."""
    if actuator not in ACTUATOR_MODELS:
        raise ValueError(f"unknown actuator model '{actuator}' (choose from {', '.join(ACTUATOR_MODELS)})")
    if for_training:
        from ufo_core.robot.simplify import simplify_collisions

        simplified = simplify_collisions(robot.mjcf_path, shapes=colliders, feet=foot_bodies(robot))
        spec = mujoco.MjSpec.from_string(simplified.xml)
    elif spec is None:
        spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
    spec.option.timestep = 1.0 / physics_hz
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.ls_iterations = LINESEARCH_ITERATIONS
    for old in list(spec.actuators):
        spec.delete(old)
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    joints = {j.name: j for j in spec.joints}
    rs = robot.spec
    for i, joint in enumerate(rs.joints):
        j = joints[joint.name]
        j.armature = joint.armature
        j.frictionloss = JOINT_FRICTIONLOSS
        j.damping = np.zeros(3)  # no passive damping: the PD supplies it
        kp, kd, effort = float(rs.kp[i]), float(rs.kd[i]), float(joint.effort_limit)
        act = spec.add_actuator(name=f"pd_{joint.name}", target=joint.name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        if actuator == "dc-motor":
            _set_dc_motor(act, kp=kp, kd=kd, effort=effort, velocity=float(joint.velocity_limit))
        else:
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.gainprm[0] = kp
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm[:3] = [0.0, -kp, -kd]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-effort, effort]
    for geom in spec.geoms:
        if geom.parent.name != spec.worldbody.name:
            geom.priority = 0
    if not any(g.type == mujoco.mjtGeom.mjGEOM_PLANE for g in spec.worldbody.geoms):
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    bodies = watched_bodies(robot)
    for name in bodies:
        spec.add_sensor(name=f"contact_{name}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_BODY, objname=name, intprm=list(_FORCE_NET))
    excluded = _overlapping_pairs(spec.compile(), robot)
    for a, b in excluded:
        spec.add_exclude(bodyname1=a, bodyname2=b)
    model = spec.compile()
    adr = np.array([model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"contact_{b}")]
                    for b in bodies])
    return SimModel(model=model, physics_hz=physics_hz, sensor_bodies=bodies, contact_sensor_adr=adr,
                    excluded_pairs=excluded)


def _set_dc_motor(act: mujoco.MjsActuator, *, kp: float, kd: float, effort: float, velocity: float) -> None:
    """A MuJoCo `dcmotor` with a PD position controller whose torque–speed line runs from `effort` at rest
    to 0 at `velocity` (module docstring); no inductance, thermal model, cogging or friction."""
    k = DC_MOTOR_CONSTANT
    act.set_to_dcmotor(motorconst=[k, k], resistance=k * k * velocity / effort,
                       controller=[kp, 0.0, kd, 0.0, 0.0, k * velocity], ctrlspec=int(mujoco.mjtCtrlInput.mjINPUT_POS))


def _overlapping_pairs(model: mujoco.MjModel, robot: RobotModel) -> list[tuple[str, str]]:
    """Robot body pairs in contact with each other in the default pose."""
    data = mujoco.MjData(model)
    indexed = RobotModel(spec=robot.spec, model=model, mjcf_path=robot.mjcf_path)
    data.qpos[:] = indexed.default_qpos()
    data.qpos[2] += 1.0  # lift off the floor: only robot-robot contacts count
    mujoco.mj_forward(model, data)
    pairs = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if b1 > 0 and b2 > 0:
            pairs.add(tuple(sorted((model.body(b1).name, model.body(b2).name))))
    return sorted(pairs)
