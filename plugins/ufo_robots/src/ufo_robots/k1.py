"""Booster K1 22-DoF, on the manufacturer's MJCF (BoosterRobotics/booster_assets, BSD-3-Clause, Booster
Robotics). No package index ships that model, so ufo ships only `K1_DOWNLOAD` (the pinned commit's
`robots/K1/K1_22dof.xml` and the 24 meshes it references, with sizes and SHA-256) for `ufo robot fetch
booster-k1`; `UFO_K1_MJCF` points at any other copy.

Where the numbers come from:

* Joints: the XML's 22 hinges in XML order, which is also its actuator order and booster_assets'
  `K1_JOINT_NAMES`. Three names carry a leading "A"/"AA" in the original; motion files that drop it (MimicKit's
  K1 model) map through `joint_aliases`.
* Effort limits: the XML motors' `forcerange` (they have no `ctrlrange` and unit gear, so that is the torque
  limit); the URDF's `<limit effort>` at the same commit agrees.
* Velocity limits: the URDF's `<limit velocity>` at the same commit; the MJCF states none.
* Armature: the XML's joint armature (motor reflected inertia).
* Gains: explicit, Booster's own RL training values for K1 (BoosterRobotics/booster_train @ b77e0e95,
  `assets/robots/booster.py`): hips and knees Kp 80 / Kd 2, ankles 30 / 2, arms and head 4 / 1. The armature
  rule used for G1 (Kp = J·ω², Kd = 2ζ·J·ω, ω = 2π·10 Hz, ζ = 2) does not suit K1's legs, whose motors have a
  large reflected inertia for their torque: it gives hip pitch Kp 189, hip roll 134, hip yaw 112, knee 378
  and ankles 223, which reach the 20–40 N·m limits after 0.09–0.26 rad of error, and it would shrink the
  effort-over-Kp action scale to 0.02–0.07 rad per unit of action (G1's hips: 0.35), so that the legs could
  move only ±0.1–0.3 rad around the default pose. With Booster's gains the action scale is the one Booster
  trains with (0.25·effort/Kp: hips and knees 0.06–0.125, ankles 0.17, arms 0.875, head 0.375 rad). For the
  arms the rule gives about the same Kp (J = 0.001: 3.9); Booster's Kd 1 instead of the rule's 0.25 suits
  the links' own inertia (0.034 kg·m² about the shoulder in the default pose, 34 times the motor's), which
  Kp 4 / Kd 1 damps (ζ ≈ 1.4) where Kd 0.25 would ring (ζ ≈ 0.3).
  These gains do not hold the robot up by themselves: with zero action it tips over after about 1.4 s in
  MuJoCo (ankle Kp 30 is too soft for a passive stance, 80 would hold it). Policies balance actively.
* Default pose: arms hanging at the sides (shoulder roll ∓1.3, as Booster's), elbows bent 0.3 rad off their
  limit at 0, knees bent with the soles level (hip pitch −0.2, knee 0.4, ankle pitch −0.2: the three pitch
  axes are parallel, so their sum sets the sole's pitch).
* Standing height: the Trunk height that puts the lowest point of the foot boxes at z = 0 in that pose.
"""

from __future__ import annotations

from ufo_core.robot import JointSpec, KeyBodies, MjcfSource, RobotSpec
from ufo_core.robot.fetch import RobotDownload, RobotFile

REPO = "BoosterRobotics/booster_assets"
COMMIT = "486da0f864016676de6dab724fd60a8a551655d1"


def _file(path: str, size: int, sha256: str) -> RobotFile:
    return RobotFile(path=path, bytes=size, sha256=sha256)


#: The pinned model: the MJCF and every mesh it references, paths relative to `robots/K1/` of the source.
K1_DOWNLOAD = RobotDownload(
    repo=REPO,
    commit=COMMIT,
    license="BSD-3-Clause",
    base_url=f"https://raw.githubusercontent.com/{REPO}/{COMMIT}/robots/K1/",
    mjcf="K1_22dof.xml",
    files=[
        _file("K1_22dof.xml", 17808, "51954b1317d1afd386da28a5b28ebe7a536d79b94ded8ab61358daa3ab50bf83"),
        _file("meshes/Trunk.STL", 356484, "6c2fc1adb1d3d23c081b6cebab1a4d1da57adbd726d6e72c143281ba696ddd5d"),
        _file("meshes/K1logo.STL", 150584, "93aab425a2e953fdd1c704ce9d9a4fb8d8431da9cc0cc4d2648838b11c47b487"),
        _file("meshes/Head_1.STL", 509184, "9ab00ca2c2ae9b27cdd54cdbbe7d9e50b1873f5815163aef5d719beceb445c96"),
        _file("meshes/Head_2.STL", 1502334, "ae8f81b864fd0f16efaab6b0ee697a0fd80e54c2bd38f48526a326bc03085020"),
        _file("meshes/Left_Arm_1.STL", 142584, "e1a6de4b34f17260daa09b81aa3bc115d450787b808190aca286073b45540775"),
        _file("meshes/Left_Arm_2.STL", 1258184, "b5861bc9f6119baf50f131bbc4f6420867e63c7c1de31792d1e788cac70ad8ae"),
        _file("meshes/Left_Arm_3.STL", 147484, "5424bdfedad4e70edc2dab6587bf0062c44489768c6e53ba4c2e58d700267f78"),
        _file("meshes/Left_Arm_4.STL", 117584, "e7de1dc79b85b23792eaf8d49688891876f46b4eab7234f2513ae9e241a72b14"),
        _file("meshes/Right_Arm_1.STL", 142084, "1dc1518437d0b2de09d7c559d13f620ee4910b985ca0b70cb387f29fad67a7d6"),
        _file("meshes/Right_Arm_2.STL", 1222784, "2f7f4bf14aac5fdb06974c2336be24b5f5577b069a6e0a36e98a443779bb15cc"),
        _file("meshes/Right_Arm_3.STL", 216234, "e3ae9cbd20736f4c3b29b2a455b07d8a59e6c093258d467fc20ecd4dc4b7486d"),
        _file("meshes/Right_Arm_4.STL", 117884, "4a70e0006cc89bfeacb9b825821cdf715113b9cf7d267de6fe4b64ad3e5b9aad"),
        _file("meshes/Left_Hip_Pitch.STL", 132784, "ca604e643aaf41ec4d05c8a13ff66ce39587f9d80be7268376c2a6368decd55f"),
        _file("meshes/Left_Hip_Roll.STL", 37584, "aa278205ca751295c3d073ca3ddf682762a66218e6e5f239a22109b1d8f5ecf9"),
        _file("meshes/Left_Hip_Yaw.STL", 211384, "2d8ed37c3a7c954937d5e3b462869f93292e4c4b76047fd4667380fedd3d66d2"),
        _file("meshes/Left_Shank.STL", 314184, "0e99f5850ba752492a7d5fa0fb066efae03823cb4020e7e57a38e652a34be85c"),
        _file("meshes/Left_Ankle_Cross.STL", 105984,
              "1798cb3b9721d82c913ce4b0080da9c0eaa69749445bc4a8d6f13dc6a69da232"),
        _file("meshes/Left_Foot.STL", 2244834, "1a391f4b3b87a27726e09f15f6d2ce7795c702c13c0d76307d4756d8aeaadde3"),
        _file("meshes/Right_Hip_Pitch.STL", 132784,
              "ab6052ca8f6a2ddf75ad536e3daf51024cbd8f6b9fa5ca36a8ac966347d850ac"),
        _file("meshes/Right_Hip_Roll.STL", 37584, "9655e49b0ae12366eb8dba28dcc9593d63d6ec7a8431d90dc692041c8bb74765"),
        _file("meshes/Right_Hip_Yaw.STL", 211284, "dd54f3cd1cdbaead210692a4cd4e131a1b696ceefd9715ab1eb6a8e9f44d88aa"),
        _file("meshes/Right_Shank.STL", 314284, "6a7e831055148894ba623bf8d2eca27f2cef32e324819566c39e33cb12c0b4f9"),
        _file("meshes/Right_Ankle_Cross.STL", 105984,
              "fd59798e9b4b55661372b601db3dbec9ef5567256b631c3d679a2e3446638256"),
        _file("meshes/Right_Foot.STL", 2245984, "059b969922a9a31eb40828206070731d3612453f3aa3c2559702c566abb4b0fd"),
    ],
)

# part -> (effort N·m, velocity rad/s, armature kg·m², Kp N·m/rad, Kd N·m·s/rad)
_MOTORS = {
    "head": (6.0, 18.0, 0.002, 4.0, 1.0),
    "arm": (14.0, 18.0, 0.001, 4.0, 1.0),
    "Hip_Pitch": (30.0, 7.1, 0.0478125, 80.0, 2.0),
    "Hip_Roll": (35.0, 12.9, 0.0339552, 80.0, 2.0),
    "Hip_Yaw": (20.0, 18.1, 0.0282528, 80.0, 2.0),
    "Knee_Pitch": (40.0, 12.5, 0.095625, 80.0, 2.0),
    "Ankle_Pitch": (20.0, 18.1, 0.0565, 30.0, 2.0),
    "Ankle_Roll": (20.0, 18.1, 0.0565, 30.0, 2.0),
}
_ARM = ("Shoulder_Pitch", "Shoulder_Roll", "Elbow_Pitch", "Elbow_Yaw")
_LEG = ("Hip_Pitch", "Hip_Roll", "Hip_Yaw", "Knee_Pitch", "Ankle_Pitch", "Ankle_Roll")
# Default positions: arm joints by side (the left and right roll/yaw axes mirror each other, so the signs
# differ), leg joints by part (their axes agree on both sides).
_DEFAULTS = {"Left_Shoulder_Roll": -1.3, "Right_Shoulder_Roll": 1.3, "Left_Elbow_Yaw": -0.3,
             "Right_Elbow_Yaw": 0.3, "Hip_Pitch": -0.2, "Knee_Pitch": 0.4, "Ankle_Pitch": -0.2}
#: Trunk height with the soles of the default pose on the ground (FK: lowest foot-box point at z = 0).
STANDING_HEIGHT = 0.5434


def _joint(name: str, motor: str, pose_key: str) -> JointSpec:
    """Joint `name` with the limits and gains of `motor`, at the default position listed under `pose_key`."""
    effort, velocity, armature, kp, kd = _MOTORS[motor]
    return JointSpec(name=name, default_pos=_DEFAULTS.get(pose_key, 0.0), effort_limit=effort,
                     velocity_limit=velocity, armature=armature, kp=kp, kd=kd)


def _joints() -> list[JointSpec]:
    """The 22 joints in XML order; the original prefixes the first head and shoulder joints with A/AA."""
    joints = [_joint("AAHead_yaw", "head", "Head_yaw"), _joint("Head_pitch", "head", "Head_pitch")]
    for side in ("Left", "Right"):
        for part in _ARM:
            name = f"{side}_{part}"
            joints.append(_joint(f"A{name}" if part == "Shoulder_Pitch" else name, "arm", name))
    for side in ("Left", "Right"):
        joints += [_joint(f"{side}_{part}", part, part) for part in _LEG]
    return joints


def k1_spec() -> RobotSpec:
    feet = ["left_foot_link", "right_foot_link"]
    return RobotSpec(
        name="booster-k1",
        description=f"Booster K1 22-DoF ({REPO} robots/K1/K1_22dof.xml @ {COMMIT[:8]})",
        mjcf=MjcfSource(env_var="UFO_K1_MJCF", download=K1_DOWNLOAD,
                        hint="Run `ufo robot fetch booster-k1` to download the pinned model (BSD-3-Clause, "
                             "Booster Robotics, about 12 MB), or point UFO_K1_MJCF at your own K1_22dof.xml "
                             "(its meshes/ folder next to it)."),
        root_joint="world_joint",
        joints=_joints(),
        key_bodies=KeyBodies(root="Trunk", torso="Trunk", head="Head_2", left_foot=feet[0], right_foot=feet[1],
                             left_hand="left_hand_link", right_hand="right_hand_link"),
        contact_bodies=feet,
        # Links with a collider that should never touch the ground: trunk, hips, shoulders. (The hip-pitch and
        # shoulder-pitch links have visual meshes only, so a contact sensor there would always read zero.)
        undesired_contact_bodies=["Trunk"] + [f"{side}_{link}" for side in ("Left", "Right")
                                              for link in ("Hip_Roll", "Hip_Yaw", "Arm_2")],
        joint_aliases={"Head_yaw": "AAHead_yaw", "Left_Shoulder_Pitch": "ALeft_Shoulder_Pitch",
                       "Right_Shoulder_Pitch": "ARight_Shoulder_Pitch"},
        ankle_roll_joints=["Left_Ankle_Roll", "Right_Ankle_Roll"],
        standing_height=STANDING_HEIGHT,
    )
