<!--
  What all four CALVIN scenes share: physics options (PyBullet's 1/240 s step, gravity -9.8), rendering defaults,
  the default classes of the desk parts and blocks, the floor, lights and the static camera.
  Included (with panda_longer_finger.xml) by the per-scene MJCF that scene_params.build_scene_xml() writes.
-->
<mujoco model="calvin_common">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004166666666666667" gravity="0 0 -9.8" integrator="implicitfast" cone="elliptic"
          impratio="5"/>
  <size memory="4M"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="20"/>
  </visual>

  <default>
    <!-- Everything that is not the robot: contype 1, colliding with the robot (contype 2) and each other. -->
    <default class="desk">
      <geom type="box" contype="1" conaffinity="3" condim="3" friction="0.7 0.005 0.0001" material="desk"/>
      <default class="desk_visual">
        <geom contype="0" conaffinity="0" group="2" mass="0"/>
      </default>
      <default class="handle">
        <geom type="capsule" material="handle"/>
      </default>
      <!-- calvin_env doors and switch: VELOCITY_CONTROL target 0 with force 4 = 4 N Coulomb friction. The friction
           constraint is made nearly hard (solimpfriction): with MuJoCo's default softness the switch creeps down
           its slope under gravity (2 N < 4 N) by ~1 cm a second. -->
      <default class="door">
        <joint type="slide" frictionloss="4" damping="1" armature="0.01" solreflimit="0.004 1"
               solreffriction="0.0084 1" solimpfriction="0.999 0.9999 0.001"/>
      </default>
      <!-- calvin_env button: POSITION_CONTROL target 0 with force 4 = a spring saturating at 4 N -->
      <default class="button">
        <joint type="slide" damping="2" armature="0.005" solreflimit="0.004 1"/>
        <position kp="2000" forcerange="-4 4"/>
      </default>
    </default>
    <default class="block">
      <!-- calvin_env blocks: 1 kg, lateral friction 0.7. Their spinning friction (0.001) is negligible, so condim 3
           (no torsional friction) on block-desk contacts; block-finger contacts take the fingers' condim 4. -->
      <geom type="box" contype="1" conaffinity="3" condim="3" friction="0.7 0.001 0.0001"/>
    </default>
  </default>

  <asset>
    <!-- a small checker texture: on a software renderer (llvmpipe) a 512² one costs ~1 ms more a frame -->
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.97 0.97 0.97" rgb2="0.82 0.82 0.84"
             width="32" height="32"/>
    <material name="floor" texture="floor_tex" texrepeat="7 7" reflectance="0.05"/>
    <material name="handle" rgba="0.28 0.28 0.3 1" specular="0.4"/>
    <material name="button" rgba="0.05 0.05 0.05 1" specular="0.5"/>
    <material name="switch" rgba="0.3 0.3 0.32 1"/>
    <material name="light_off" rgba="1 1 1 1" emission="0.2"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="-0.3 0.3 -1" diffuse="0.55 0.55 0.55"
           specular="0.1 0.1 0.1" castshadow="true"/>
    <!-- calvin_env plane.urdf: the floor at z = 0. Finite (3 m x 3 m covers both cameras' views) and drawn as few
         quads (third size = grid spacing): a fine grid costs ~1 ms a frame on a software renderer. -->
    <geom name="floor" type="plane" size="3 3 1" material="floor" contype="1" conaffinity="3"/>
    <!-- calvin_env static camera: look_from (2.871459, -2.166602, 2.555160), look_at (-0.026242, -0.030233, 0.392),
         up (0.404140, 0.226298, 0.886262), vertical fov 10 deg -->
    <camera name="static" pos="2.871459 -2.166602 2.555160"
            xyaxes="0.723244 0.514123 -0.46108 -0.030261 0.690611 0.722593" fovy="10"/>
  </worldbody>
</mujoco>
