<!--
  MiniARM: 7 revolute joints in series (shoulder yaw/pitch, upper-arm roll, elbow, forearm
  roll, wrist pitch, pointer roll) with a pointer. No public specification exists: every
  dimension, limit and servo figure here is a documented assumption (see models/README.md).
  S-R-S layout: the three shoulder axes meet at the shoulder point and the three wrist axes at
  the wrist point, so the MMC read-back of ik/mmc.py is exact. At q = 0 the arm stands
  straight up along +z; every pitch joint turns about its local +y, every roll and yaw joint
  about its local +z (the segment's axis).
  This file is the one source of geometry, limits and servo speeds: ik/, the simulator and
  the device emulator read them from here.
-->
<mujoco model="miniarm">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast"/>

  <custom>
    <!-- No-load servo speeds in model joint order, rad/s (see models/README.md). -->
    <numeric name="velocity_limit" data="4.8 4.8 4.8 4.8 6.0 6.0 6.0"/>
  </custom>

  <default>
    <default class="miniarm">
      <joint type="hinge" damping="0.05" frictionloss="0.01"/>
      <default class="servo_large">
        <joint armature="0.005"/>
        <position kp="30" kv="1.5" forcerange="-3.7 3.7" inheritrange="1"/>
      </default>
      <default class="servo_small">
        <joint armature="0.002"/>
        <position kp="10" kv="0.4" forcerange="-1.5 1.5" inheritrange="1"/>
      </default>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0"
              rgba="0.82 0.82 0.85 1"/>
      </default>
      <default class="servo_case">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0"
              rgba="0.15 0.15 0.17 1"/>
      </default>
      <default class="tip">
        <!-- The only collision geom of the arm: touches board cells and the table. -->
        <geom type="sphere" size="0.004" contype="2" conaffinity="1" group="3" density="0"
              condim="3" friction="0.8 0.005 0.0001" rgba="0.9 0.2 0.1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="miniarm">
      <geom class="visual" type="cylinder" size="0.045 0.06" pos="0 0 0.06"/>
      <body name="shoulder_yaw_link" pos="0 0 0.15" gravcomp="1">
        <inertial pos="0 0 -0.02" mass="0.15" diaginertia="1e-4 1e-4 8e-5"/>
        <joint name="shoulder_yaw" class="servo_large" axis="0 0 1" range="-2.618 2.618"/>
        <geom class="servo_case" size="0.02 0.025 0.02" pos="0 0 -0.02"/>
        <body name="shoulder_pitch_link" gravcomp="1">
          <inertial pos="0 0 0" mass="0.15" diaginertia="8e-5 1e-4 1e-4"/>
          <joint name="shoulder_pitch" class="servo_large" axis="0 1 0" range="-1.92 1.92"/>
          <geom class="servo_case" size="0.02 0.03 0.02"/>
          <body name="upper_arm_link" gravcomp="1">
            <inertial pos="0 0 0.09" mass="0.25" diaginertia="8e-4 8e-4 5e-5"/>
            <joint name="upper_arm_roll" class="servo_large" axis="0 0 1" range="-2.618 2.618"/>
            <geom class="visual" size="0.016" fromto="0 0 0 0 0 0.18"/>
            <body name="elbow_link" pos="0 0 0.18" gravcomp="1">
              <inertial pos="0 0 0.02" mass="0.12" diaginertia="5e-5 5e-5 3e-5"/>
              <joint name="elbow" class="servo_large" axis="0 1 0" range="-2.53 2.53"/>
              <geom class="servo_case" size="0.018 0.025 0.018"/>
              <body name="forearm_link" gravcomp="1">
                <inertial pos="0 0 0.08" mass="0.15" diaginertia="4e-4 4e-4 3e-5"/>
                <joint name="forearm_roll" class="servo_small" axis="0 0 1"
                       range="-2.618 2.618"/>
                <geom class="visual" size="0.013" fromto="0 0 0 0 0 0.16"/>
                <body name="wrist_link" pos="0 0 0.16" gravcomp="1">
                  <inertial pos="0 0 0" mass="0.06" diaginertia="1.5e-5 1.5e-5 1e-5"/>
                  <joint name="wrist_pitch" class="servo_small" axis="0 1 0" range="-2.09 2.09"/>
                  <geom class="servo_case" size="0.014 0.02 0.014"/>
                  <body name="pointer_link" gravcomp="1">
                    <inertial pos="0 0 0.05" mass="0.04" diaginertia="4e-5 4e-5 2e-6"/>
                    <joint name="pointer_roll" class="servo_small" axis="0 0 1"
                           range="-2.618 2.618"/>
                    <geom class="visual" size="0.005" fromto="0 0 0 0 0 0.096"
                          rgba="0.3 0.3 0.32 1"/>
                    <geom name="tip" class="tip" pos="0 0 0.1"/>
                    <site name="tip" pos="0 0 0.1" size="0.002" group="4"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_yaw" joint="shoulder_yaw" class="servo_large"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" class="servo_large"/>
    <position name="upper_arm_roll" joint="upper_arm_roll" class="servo_large"/>
    <position name="elbow" joint="elbow" class="servo_large"/>
    <position name="forearm_roll" joint="forearm_roll" class="servo_small"/>
    <position name="wrist_pitch" joint="wrist_pitch" class="servo_small"/>
    <position name="pointer_roll" joint="pointer_roll" class="servo_small"/>
  </actuator>

  <keyframe>
    <!-- Pointer straight down, tip 6 cm above the table over the default board centre. -->
    <key name="home" qpos="0 0.726 0 1.736 0 0.68 0" ctrl="0 0.726 0 1.736 0 0.68 0"/>
  </keyframe>
</mujoco>
