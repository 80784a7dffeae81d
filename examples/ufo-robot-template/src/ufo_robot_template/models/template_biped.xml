<!--
  template_biped: a small humanoid (21 DoF, 20.5 kg, 1.0 m) built from primitives for ufo's robot-plugin
  template (examples/ufo-robot-template). Written for ufo; Apache-2.0, like the rest of the repository.

  Conventions (the same as Unitree G1's, so motion tools behave alike):
    x forward, y left, z up; every pitch axis is +y, so a positive hip pitch swings the leg back, a positive
    knee bends it, a negative elbow lifts the forearm forward; a positive roll moves a left limb outwards.
  What ufo reads from this file:
    * the joints, in qpos order (left leg, right leg, waist, left arm, right arm) and their ranges;
    * `armature` (reflected rotor inertia, kg m^2): ufo's PD rule makes Kp = J w^2, Kd = 4 J w (w = 2 pi 10 Hz);
    * the motors' ctrlrange (torque limits, N m): `ufo robot init` copies them into the spec's effort limits.
      ufo replaces these motors by its own PD actuators; they are here for `ufo robot init` and for viewers;
    * the `stand` keyframe: `ufo robot init` takes the default pose and standing height from it;
    * the collision geoms (contype/conaffinity 1). Geoms with contype = conaffinity = 0 are visual only;
      links without a collider carry an explicit <inertial>.
  There is no floor: ufo adds one (and its contact sensors) when it builds the simulation model.
-->
<mujoco model="template_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005"/>

  <default>
    <joint type="hinge" damping="0" frictionloss="0"/>
    <geom contype="1" conaffinity="1" friction="1 0.005 0.0001" rgba="0.75 0.77 0.8 1"/>
    <motor ctrllimited="true"/>
    <!-- Motor classes: armature (kg m^2) and torque limit (N m). -->
    <default class="hip_knee">
      <joint armature="0.03"/>
      <motor ctrlrange="-80 80"/>
    </default>
    <default class="ankle_pitch">
      <joint armature="0.03"/>
      <motor ctrlrange="-40 40"/>
    </default>
    <default class="yaw_roll">
      <joint armature="0.02"/>
      <motor ctrlrange="-40 40"/>
    </default>
    <default class="arm">
      <joint armature="0.005"/>
      <motor ctrlrange="-15 15"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" rgba="0.35 0.37 0.42 1"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <body name="pelvis" pos="0 0 0.5744">
      <freejoint name="root"/>
      <geom name="pelvis" type="box" size="0.05 0.08 0.04" mass="3" rgba="0.3 0.32 0.38 1"/>

      <!-- left leg -->
      <body name="left_hip_pitch_link" pos="0 0.07 -0.045">
        <joint name="left_hip_pitch_joint" class="hip_knee" axis="0 1 0" range="-2.2 0.8"/>
        <inertial pos="0 0 0" mass="0.4" diaginertia="0.0003 0.0003 0.0003"/>
        <geom class="visual" type="sphere" size="0.035"/>
        <body name="left_hip_roll_link">
          <joint name="left_hip_roll_joint" class="hip_knee" axis="1 0 0" range="-0.4 1.5"/>
          <inertial pos="0 0 0" mass="0.4" diaginertia="0.0003 0.0003 0.0003"/>
          <body name="left_hip_yaw_link">
            <joint name="left_hip_yaw_joint" class="yaw_roll" axis="0 0 1" range="-0.8 0.8"/>
            <geom name="left_thigh" type="capsule" fromto="0 0 -0.04 0 0 -0.21" size="0.035" mass="1.5"/>
            <body name="left_knee_link" pos="0 0 -0.24">
              <joint name="left_knee_joint" class="hip_knee" axis="0 1 0" range="-0.05 2.4"/>
              <geom name="left_shin" type="capsule" fromto="0 0 -0.03 0 0 -0.21" size="0.03" mass="1"/>
              <body name="left_ankle_pitch_link" pos="0 0 -0.24">
                <joint name="left_ankle_pitch_joint" class="ankle_pitch" axis="0 1 0" range="-0.8 0.6"/>
                <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
                <geom class="visual" type="sphere" size="0.025"/>
                <body name="left_ankle_roll_link">
                  <joint name="left_ankle_roll_joint" class="yaw_roll" axis="1 0 0" range="-0.3 0.3"/>
                  <geom name="left_foot" type="box" pos="0.02 0 -0.04" size="0.09 0.045 0.015" mass="0.5"
                        rgba="0.3 0.32 0.38 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- right leg: the left one mirrored (y and the roll ranges) -->
      <body name="right_hip_pitch_link" pos="0 -0.07 -0.045">
        <joint name="right_hip_pitch_joint" class="hip_knee" axis="0 1 0" range="-2.2 0.8"/>
        <inertial pos="0 0 0" mass="0.4" diaginertia="0.0003 0.0003 0.0003"/>
        <geom class="visual" type="sphere" size="0.035"/>
        <body name="right_hip_roll_link">
          <joint name="right_hip_roll_joint" class="hip_knee" axis="1 0 0" range="-1.5 0.4"/>
          <inertial pos="0 0 0" mass="0.4" diaginertia="0.0003 0.0003 0.0003"/>
          <body name="right_hip_yaw_link">
            <joint name="right_hip_yaw_joint" class="yaw_roll" axis="0 0 1" range="-0.8 0.8"/>
            <geom name="right_thigh" type="capsule" fromto="0 0 -0.04 0 0 -0.21" size="0.035" mass="1.5"/>
            <body name="right_knee_link" pos="0 0 -0.24">
              <joint name="right_knee_joint" class="hip_knee" axis="0 1 0" range="-0.05 2.4"/>
              <geom name="right_shin" type="capsule" fromto="0 0 -0.03 0 0 -0.21" size="0.03" mass="1"/>
              <body name="right_ankle_pitch_link" pos="0 0 -0.24">
                <joint name="right_ankle_pitch_joint" class="ankle_pitch" axis="0 1 0" range="-0.8 0.6"/>
                <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
                <geom class="visual" type="sphere" size="0.025"/>
                <body name="right_ankle_roll_link">
                  <joint name="right_ankle_roll_joint" class="yaw_roll" axis="1 0 0" range="-0.3 0.3"/>
                  <geom name="right_foot" type="box" pos="0.02 0 -0.04" size="0.09 0.045 0.015" mass="0.5"
                        rgba="0.3 0.32 0.38 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- upper body -->
      <body name="torso_link" pos="0 0 0.05">
        <joint name="waist_yaw_joint" class="yaw_roll" axis="0 0 1" range="-1.5 1.5"/>
        <geom name="torso" type="box" pos="0 0 0.12" size="0.055 0.09 0.1" mass="6"/>
        <body name="head_link" pos="0 0 0.3">
          <geom name="head" type="sphere" size="0.065" mass="1" rgba="0.3 0.32 0.38 1"/>
        </body>

        <!-- left arm -->
        <body name="left_shoulder_pitch_link" pos="0 0.14 0.19">
          <joint name="left_shoulder_pitch_joint" class="arm" axis="0 1 0" range="-3 1"/>
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
          <geom class="visual" type="sphere" size="0.03"/>
          <body name="left_shoulder_roll_link">
            <joint name="left_shoulder_roll_joint" class="arm" axis="1 0 0" range="-0.3 2.5"/>
            <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
            <body name="left_shoulder_yaw_link">
              <joint name="left_shoulder_yaw_joint" class="arm" axis="0 0 1" range="-1.5 1.5"/>
              <geom name="left_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.17" size="0.028" mass="0.5"/>
              <body name="left_elbow_link" pos="0 0 -0.19">
                <joint name="left_elbow_joint" class="arm" axis="0 1 0" range="-2.5 0.1"/>
                <geom name="left_forearm" type="capsule" fromto="0 0 0 0 0 -0.15" size="0.024" mass="0.35"/>
              </body>
            </body>
          </body>
        </body>

        <!-- right arm -->
        <body name="right_shoulder_pitch_link" pos="0 -0.14 0.19">
          <joint name="right_shoulder_pitch_joint" class="arm" axis="0 1 0" range="-3 1"/>
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
          <geom class="visual" type="sphere" size="0.03"/>
          <body name="right_shoulder_roll_link">
            <joint name="right_shoulder_roll_joint" class="arm" axis="1 0 0" range="-2.5 0.3"/>
            <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
            <body name="right_shoulder_yaw_link">
              <joint name="right_shoulder_yaw_joint" class="arm" axis="0 0 1" range="-1.5 1.5"/>
              <geom name="right_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.17" size="0.028" mass="0.5"/>
              <body name="right_elbow_link" pos="0 0 -0.19">
                <joint name="right_elbow_joint" class="arm" axis="0 1 0" range="-2.5 0.1"/>
                <geom name="right_forearm" type="capsule" fromto="0 0 0 0 0 -0.15" size="0.024" mass="0.35"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- the thighs swing right under the pelvis box: no pelvis-thigh contact -->
    <exclude body1="pelvis" body2="left_hip_yaw_link"/>
    <exclude body1="pelvis" body2="right_hip_yaw_link"/>
  </contact>

  <actuator>
    <motor name="left_hip_pitch" joint="left_hip_pitch_joint" class="hip_knee"/>
    <motor name="left_hip_roll" joint="left_hip_roll_joint" class="hip_knee"/>
    <motor name="left_hip_yaw" joint="left_hip_yaw_joint" class="yaw_roll"/>
    <motor name="left_knee" joint="left_knee_joint" class="hip_knee"/>
    <motor name="left_ankle_pitch" joint="left_ankle_pitch_joint" class="ankle_pitch"/>
    <motor name="left_ankle_roll" joint="left_ankle_roll_joint" class="yaw_roll"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch_joint" class="hip_knee"/>
    <motor name="right_hip_roll" joint="right_hip_roll_joint" class="hip_knee"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw_joint" class="yaw_roll"/>
    <motor name="right_knee" joint="right_knee_joint" class="hip_knee"/>
    <motor name="right_ankle_pitch" joint="right_ankle_pitch_joint" class="ankle_pitch"/>
    <motor name="right_ankle_roll" joint="right_ankle_roll_joint" class="yaw_roll"/>
    <motor name="waist_yaw" joint="waist_yaw_joint" class="yaw_roll"/>
    <motor name="left_shoulder_pitch" joint="left_shoulder_pitch_joint" class="arm"/>
    <motor name="left_shoulder_roll" joint="left_shoulder_roll_joint" class="arm"/>
    <motor name="left_shoulder_yaw" joint="left_shoulder_yaw_joint" class="arm"/>
    <motor name="left_elbow" joint="left_elbow_joint" class="arm"/>
    <motor name="right_shoulder_pitch" joint="right_shoulder_pitch_joint" class="arm"/>
    <motor name="right_shoulder_roll" joint="right_shoulder_roll_joint" class="arm"/>
    <motor name="right_shoulder_yaw" joint="right_shoulder_yaw_joint" class="arm"/>
    <motor name="right_elbow" joint="right_elbow_joint" class="arm"/>
  </actuator>

  <keyframe>
    <!-- root xyz, root quaternion (w x y z), then the 21 joints in qpos order -->
    <key name="stand" qpos="0 0 0.5744 1 0 0 0
                            -0.12 0 0 0.3 -0.18 0  -0.12 0 0 0.3 -0.18 0
                            0
                            0 0 0 -0.3  0 0 0 -0.3"/>
  </keyframe>
</mujoco>
