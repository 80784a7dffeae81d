"""The RobotSpec of `template-biped`, the small humanoid in `models/template_biped.xml` (written for this
template, Apache-2.0).

Every number here is either read off the MJCF (joint names and order, armature, torque limits, default pose,
standing height) or a choice this file documents (velocity limits, key bodies, contact bodies). When you make
your own robot, `ufo robot init your_robot.xml --name your-robot` drafts the same things from your MJCF; review
the draft and transcribe it here (or ship the reviewed YAML and `RobotSpec.load` it, see the README).

- Joints: the 21 hinge joints in qpos order (left leg hip pitch/roll/yaw, knee, ankle pitch/roll; right leg;
  waist yaw; left arm shoulder pitch/roll/yaw, elbow; right arm). Control order = qpos order = actuator order.
- Motors: four classes (the MJCF's default classes), each with a torque limit (the motors' ctrlrange), a
  velocity limit (chosen: this robot has no datasheet) and an armature. Gains come from the armature by the
  core's rule Kp = J·ω², Kd = 2ζ·J·ω (ω = 2π·10 Hz, ζ = 2): J = 0.03 kg·m² gives Kp 118.4, Kd 7.54.
  The ankle pitch has the large armature on purpose: the body above the ankles is an inverted pendulum of
  m·g·h ≈ 19 kg · 9.81 · 0.52 m ≈ 98 N·m/rad, so the two ankles together need more than that stiffness to
  hold the default pose with zero action (2 × 118 N·m/rad here).
- Default pose: the MJCF's `stand` keyframe: hip pitch −0.12, knee 0.3, ankle pitch −0.18 (they sum to zero,
  so the feet are flat under an upright pelvis), elbows −0.3 (forearms a little forward). The hip/ankle split
  is the one that keeps the pelvis upright under PD with zero action (simulated: with −0.1 / −0.2 the PD
  deflections under gravity settle it 0.026 rad forward, with −0.12 / −0.18 at < 0.001 rad).
- Standing height: the root height of that keyframe, which puts the soles at z = 0 (FK: 0.574397 m).
- Key bodies: the model has pelvis, torso and head bodies but no hand bodies, so each hand is an extended body
  at the tip of its forearm capsule.
- Contacts: the feet should touch the ground; pelvis, torso, head, thighs and upper arms should not (only
  bodies with colliders are listed: a body without one never touches anything).
"""

from __future__ import annotations

from ufo_core.robot import ExtendedBody, JointSpec, KeyBodies, MjcfSource, RobotSpec

NAME = "template-biped"
#: Where the MJCF is: $UFO_TEMPLATE_BIPED_MJCF if set, else the copy inside this installed package.
ENV_VAR = "UFO_TEMPLATE_BIPED_MJCF"
PACKAGE = "ufo_robot_template"
RESOURCE = "models/template_biped.xml"

#: motor class -> (effort limit N·m, velocity limit rad/s, armature kg·m²); effort and armature as in the MJCF
MOTORS = {
    "hip_knee": (80.0, 20.0, 0.03),
    "ankle_pitch": (40.0, 25.0, 0.03),
    "yaw_roll": (40.0, 25.0, 0.02),
    "arm": (15.0, 30.0, 0.005),
}
LEG = [("hip_pitch", "hip_knee"), ("hip_roll", "hip_knee"), ("hip_yaw", "yaw_roll"), ("knee", "hip_knee"),
       ("ankle_pitch", "ankle_pitch"), ("ankle_roll", "yaw_roll")]
WAIST = [("waist_yaw", "yaw_roll")]
ARM = [("shoulder_pitch", "arm"), ("shoulder_roll", "arm"), ("shoulder_yaw", "arm"), ("elbow", "arm")]
#: The `stand` keyframe of the MJCF (joints not named here are 0).
DEFAULT_POSE = {"hip_pitch": -0.12, "knee": 0.3, "ankle_pitch": -0.18, "elbow": -0.3}
#: Root height of the `stand` keyframe: the soles at z = 0 in the default pose.
STANDING_HEIGHT = 0.5744
#: Tip of the forearm capsule (fromto 0 0 0 → 0 0 −0.15, radius 0.024), in the elbow link's frame.
HAND_OFFSET = [0.0, 0.0, -0.175]


def _joint(side: str, part: str, motor: str) -> JointSpec:
    effort, velocity, armature = MOTORS[motor]
    return JointSpec(name=f"{side}{part}_joint", default_pos=DEFAULT_POSE.get(part, 0.0), effort_limit=effort,
                     velocity_limit=velocity, armature=armature)


def template_biped_spec() -> RobotSpec:
    """The spec ufo registers. Cheap: no file is read and nothing is compiled until a command needs the model."""
    sides = ("left_", "right_")
    joints = ([_joint("left_", p, m) for p, m in LEG] + [_joint("right_", p, m) for p, m in LEG]
              + [_joint("", p, m) for p, m in WAIST]
              + [_joint("left_", p, m) for p, m in ARM] + [_joint("right_", p, m) for p, m in ARM])
    return RobotSpec(
        name=NAME,
        description="Template biped 21-DoF (primitives, ufo-robot-template)",
        mjcf=MjcfSource(env_var=ENV_VAR, package=PACKAGE, resource=RESOURCE,
                        hint=f"Reinstall ufo-robot-template, or point {ENV_VAR} at your own template_biped.xml."),
        root_joint="root",
        joints=joints,
        key_bodies=KeyBodies(root="pelvis", torso="torso_link", head="head_link",
                             left_foot="left_ankle_roll_link", right_foot="right_ankle_roll_link",
                             left_hand="left_hand", right_hand="right_hand"),
        contact_bodies=["left_ankle_roll_link", "right_ankle_roll_link"],
        undesired_contact_bodies=["pelvis", "torso_link", "head_link"]
        + [f"{s}{b}" for s in sides for b in ("hip_yaw_link", "shoulder_yaw_link")],
        extended_bodies=[ExtendedBody(name=f"{s}hand", parent=f"{s}elbow_link", offset=HAND_OFFSET) for s in sides],
        ankle_roll_joints=["left_ankle_roll_joint", "right_ankle_roll_joint"],
        standing_height=STANDING_HEIGHT,
    )
