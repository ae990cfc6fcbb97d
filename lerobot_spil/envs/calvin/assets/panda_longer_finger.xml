<!--
  Franka Emika Panda with calvin_env's "panda_longer_finger" kinematics, in primitive geometry.

  Facts (not code) from calvin_env's panda_longer_finger.urdf / conf/robot/panda.yaml: joint origins and axes of the
  standard Franka chain (= Franka's modified-DH table), flange 0.107 m above link7, hand turned -pi/4 about z,
  fingers sliding 0..0.04 m along +-y of the hand from 0.0584 m, longer finger pads 0.0964 m long, TCP 0.14 m below
  the hand, gripper camera at hand (-0.1, 0, 0) rpy (1.3, 0, -1.57). Joint limits are CALVIN's IK clip limits.
  Link masses are Franka's published values; collision shapes are capsules/boxes sized from the link meshes' bounds.

  Actuators are VELOCITY servos: lerobot_spil.envs.calvin.controller recomputes their targets every physics
  substep the way PyBullet's POSITION_CONTROL motor does (v = gain * error / dt, clipped to the joint's maximum
  velocity), so ctrlrange is the velocity limit and forcerange the motor force limit.
  The finger servo gain (kv 50) is lower than the arm's: with it a blocked finger squeezes with ~20 N, enough to
  lift the 1 kg blocks (friction 1) without slipping. A stiffer finger (or CALVIN's full 200 N) makes the light
  finger sink into the block, because MuJoCo's soft contacts scale with the effective mass, and an implicit servo
  damping far above the finger's inertia weakens the contact impulse further.
  This file is included by the scene built in scene_params.py; the base pose is CALVIN's robot_base_position.
-->
<mujoco model="panda_longer_finger">
  <default>
    <default class="panda">
      <joint type="hinge" axis="0 0 1" armature="0.02" damping="0.0"/>
      <geom type="capsule" contype="2" conaffinity="1" condim="3" friction="1 0.005 0.0001" material="panda_white"/>
      <velocity kv="100" ctrlrange="-2 2"/>
      <default class="panda_visual">
        <geom contype="0" conaffinity="0" group="2" mass="0"/>
      </default>
      <default class="panda_finger">
        <joint type="slide" range="0 0.04" armature="0.02" damping="0"/>
        <!-- CALVIN finger contact: lateral friction 1.0, spinning 0.1 -->
        <geom type="box" condim="4" friction="1 0.1 0.0001" solref="0.004 1" material="panda_grey" mass="0.05"/>
        <velocity kv="50" ctrlrange="-1 1" forcerange="-200 200"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="panda_white" rgba="0.92 0.92 0.92 1" specular="0.3" shininess="0.4"/>
    <material name="panda_grey" rgba="0.78 0.78 0.8 1" specular="0.3"/>
    <material name="panda_dark" rgba="0.15 0.15 0.16 1"/>
    <!-- what the fingers look like: pads tapering from the full 0.021 x 0.023 section at the hand to a narrow tip
         (collision stays the full box) -->
    <mesh name="longer_finger_left" vertex="-0.0105 0.0039 0  0.0105 0.0039 0  -0.0105 0.027 0  0.0105 0.027 0
                                            -0.005 0.0039 0.0964  0.005 0.0039 0.0964  -0.005 0.011 0.0964
                                            0.005 0.011 0.0964"/>
    <mesh name="longer_finger_right" vertex="-0.0105 -0.0039 0  0.0105 -0.0039 0  -0.0105 -0.027 0  0.0105 -0.027 0
                                             -0.005 -0.0039 0.0964  0.005 -0.0039 0.0964  -0.005 -0.011 0.0964
                                             0.005 -0.011 0.0964"/>
  </asset>

  <worldbody>
    <body name="panda_link0" pos="-0.34 -0.46 0.24" childclass="panda" gravcomp="1">
      <!-- visual-only pedestal: white cylinder r 0.13, length 0.24, centred at world (-0.39, -0.46, 0.12) -->
      <geom name="pedestal" class="panda_visual" type="cylinder" size="0.13 0.12" pos="-0.05 0 -0.12"/>
      <geom name="link0_c" type="cylinder" size="0.09 0.07" pos="-0.04 0 0.07" mass="0"/>
      <body name="panda_link1" pos="0 0 0.333" gravcomp="1">
        <joint name="panda_joint1" range="-2.8973 2.8973"/>
        <geom name="link1_c" fromto="0 0 -0.19 0 0 0" size="0.06" mass="4.97"/>
        <body name="panda_link2" quat="1 -1 0 0" gravcomp="1">
          <joint name="panda_joint2" range="-1.7628 1.7628"/>
          <geom name="link2_c" fromto="0 0 0 0 -0.19 0" size="0.06" mass="0.646"/>
          <body name="panda_link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <joint name="panda_joint3" range="-2.8973 2.8973"/>
            <geom name="link3_c" fromto="0 0 -0.12 0 0 0" size="0.06" mass="2.0"/>
            <geom name="link3_c2" fromto="0 0 0 0.0825 0 0" size="0.055" mass="1.228"/>
            <body name="panda_link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <joint name="panda_joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_c" fromto="0 0 0 -0.0825 0 0" size="0.055" mass="1.8"/>
              <geom name="link4_c2" fromto="-0.0825 0 0 -0.0825 0.12 0" size="0.055" mass="1.787"/>
              <body name="panda_link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <joint name="panda_joint5" range="-2.8973 2.8973"/>
                <geom name="link5_c" fromto="0 0 -0.25 0 0 0" size="0.05" mass="1.226"/>
                <body name="panda_link6" quat="1 1 0 0" gravcomp="1">
                  <joint name="panda_joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_c" fromto="0 0 0 0.088 0 0" size="0.05" mass="1.666"/>
                  <body name="panda_link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <joint name="panda_joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_c" type="cylinder" size="0.045 0.03" pos="0 0 0.075" mass="0.735"
                          material="panda_dark"/>
                    <!-- flange (joint8, +0.107 z) and hand (-pi/4 about z) -->
                    <body name="panda_hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <!-- hand: body x +-0.032, y +-0.1; the finger guide below it is narrower (as on the real
                           hand), which keeps it out of the gripper camera's view as in calvin_env's renders -->
                      <geom name="hand_c" type="box" size="0.032 0.1 0.0225" pos="0 0 0.0225" mass="0.6"/>
                      <geom name="hand_guide_c" type="box" size="0.015 0.04 0.0105" pos="0 0 0.0555" mass="0.13"/>
                      <site name="tcp" pos="0 0 0.14" size="0.005" rgba="1 0 0 0.5" group="4"/>
                      <camera name="gripper" pos="-0.1 0 0"
                              xyaxes="-0.000796 1 0 0.963558 0.000767 -0.267499" fovy="75"/>
                      <body name="panda_leftfinger" pos="0 0 0.0584" gravcomp="1">
                        <joint name="panda_finger_joint1" class="panda_finger" axis="0 1 0"/>
                        <!-- longer_finger_v2 pad: x +-0.0105, y 0.0039..0.027, z 0..0.0964 -->
                        <geom name="leftfinger_c" class="panda_finger" size="0.0105 0.01155 0.0482"
                              pos="0 0.01545 0.0482" group="3"/>
                        <geom name="leftfinger_v" class="panda_visual" type="mesh" mesh="longer_finger_left"
                              material="panda_grey"/>
                      </body>
                      <body name="panda_rightfinger" pos="0 0 0.0584" gravcomp="1">
                        <joint name="panda_finger_joint2" class="panda_finger" axis="0 -1 0"/>
                        <geom name="rightfinger_c" class="panda_finger" size="0.0105 0.01155 0.0482"
                              pos="0 -0.01545 0.0482" group="3"/>
                        <geom name="rightfinger_v" class="panda_visual" type="mesh" mesh="longer_finger_right"
                              material="panda_grey"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- CALVIN's gear constraint (ratio -1) keeping the two fingers symmetric -->
    <joint name="finger_coupling" joint1="panda_finger_joint2" joint2="panda_finger_joint1" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <velocity name="panda_joint1" class="panda" joint="panda_joint1"/>
    <velocity name="panda_joint2" class="panda" joint="panda_joint2"/>
    <velocity name="panda_joint3" class="panda" joint="panda_joint3"/>
    <velocity name="panda_joint4" class="panda" joint="panda_joint4"/>
    <velocity name="panda_joint5" class="panda" joint="panda_joint5"/>
    <velocity name="panda_joint6" class="panda" joint="panda_joint6"/>
    <velocity name="panda_joint7" class="panda" joint="panda_joint7"/>
    <velocity name="panda_finger_joint1" class="panda_finger" joint="panda_finger_joint1"/>
    <velocity name="panda_finger_joint2" class="panda_finger" joint="panda_finger_joint2"/>
  </actuator>
</mujoco>
