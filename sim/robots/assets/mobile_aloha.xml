<!-- Mobile ALOHA without its arms: a holonomic base (world-aligned x/y slides and a yaw hinge, all
     velocity-servoed), a prismatic lift whose carriage carries the arm mounts, and a pan/tilt head
     with the head camera. sim/robots/mobile_aloha.py attaches gym-aloha's two ViperX arms to the
     carriage body "lift". Heights assume the floor at z = 0 and the table top at 0.75 m. -->
<mujoco model="mobile_aloha">
  <compiler angle="radian"/>
  <default>
    <default class="chassis">
      <!-- Collides with tables, objects and arms (conaffinity 1) but not the floor (contype 4). -->
      <geom contype="2" conaffinity="3" rgba="0.18 0.19 0.21 1"/>
    </default>
    <default class="frame">
      <geom contype="2" conaffinity="3" rgba="0.55 0.57 0.6 1"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2"/>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="-0.1 0 0">
      <joint name="base_x" type="slide" axis="1 0 0" damping="5"/>
      <joint name="base_y" type="slide" axis="0 1 0" damping="5"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1" damping="2"/>
      <inertial pos="0 0 0.15" mass="40" diaginertia="1.6 2.0 3.0"/>
      <geom name="chassis" class="chassis" type="box" pos="0 0 0.16" size="0.3 0.25 0.12"/>
      <geom name="wheel_fl" class="visual" type="cylinder" pos="0.2 0.26 0.08" quat="0.7071 0.7071 0 0" size="0.08 0.02" rgba="0.05 0.05 0.05 1"/>
      <geom name="wheel_fr" class="visual" type="cylinder" pos="0.2 -0.26 0.08" quat="0.7071 0.7071 0 0" size="0.08 0.02" rgba="0.05 0.05 0.05 1"/>
      <geom name="wheel_rl" class="visual" type="cylinder" pos="-0.2 0.26 0.08" quat="0.7071 0.7071 0 0" size="0.08 0.02" rgba="0.05 0.05 0.05 1"/>
      <geom name="wheel_rr" class="visual" type="cylinder" pos="-0.2 -0.26 0.08" quat="0.7071 0.7071 0 0" size="0.08 0.02" rgba="0.05 0.05 0.05 1"/>
      <!-- Lift column at the front and head mast at the back. -->
      <geom name="lift_column" class="frame" type="box" pos="0.14 0 0.53" size="0.03 0.06 0.25"/>
      <geom name="head_mast" class="frame" type="box" pos="-0.15 0 0.85" size="0.025 0.025 0.57"/>

      <!-- Carriage: z = 0 puts the arm mounts 0.78 m above the floor, just above the table top. -->
      <body name="lift" pos="0.25 0 0.77" gravcomp="1">
        <joint name="lift" type="slide" axis="0 0 1" range="0 0.35" damping="50" armature="1"/>
        <inertial pos="0 0 0" mass="4" diaginertia="0.2 0.05 0.2"/>
        <geom name="carriage" class="frame" type="box" pos="-0.04 0 -0.005" size="0.05 0.33 0.012"/>
      </body>

      <body name="head_pan" pos="-0.15 0 1.44" gravcomp="1">
        <joint name="head_pan" type="hinge" axis="0 0 1" range="-1.57 1.57" damping="0.2" armature="0.01"/>
        <inertial pos="0 0 0.02" mass="0.3" diaginertia="0.001 0.001 0.001"/>
        <geom name="head_pan_link" class="visual" type="cylinder" pos="0 0 0.02" size="0.03 0.02" rgba="0.2 0.2 0.22 1"/>
        <body name="head_tilt" pos="0 0 0.05" gravcomp="1">
          <!-- Positive tilt pitches the camera further down. -->
          <joint name="head_tilt" type="hinge" axis="0 1 0" range="-0.7 0.9" damping="0.2" armature="0.01"/>
          <inertial pos="0.03 0 0" mass="0.3" diaginertia="0.001 0.001 0.001"/>
          <geom name="head_shell" class="visual" type="box" pos="0.03 0 0" size="0.03 0.07 0.025" rgba="0.1 0.1 0.12 1"/>
          <!-- At zero tilt the camera looks 47 deg down at the middle of the workspace. -->
          <camera name="head" pos="0.065 0 0" xyaxes="0 -1 0 0.731 0 0.682" fovy="70"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="base_x" joint="base_x" kv="3000" ctrlrange="-0.5 0.5" forcerange="-1500 1500" forcelimited="true"/>
    <velocity name="base_y" joint="base_y" kv="3000" ctrlrange="-0.5 0.5" forcerange="-1500 1500" forcelimited="true"/>
    <velocity name="base_yaw" joint="base_yaw" kv="400" ctrlrange="-1.0 1.0" forcerange="-300 300" forcelimited="true"/>
    <position name="lift" joint="lift" kp="20000" dampratio="1" ctrlrange="0 0.35" forcerange="-800 800" forcelimited="true"/>
    <position name="head_pan" joint="head_pan" kp="20" dampratio="1" ctrlrange="-1.57 1.57"/>
    <position name="head_tilt" joint="head_tilt" kp="20" dampratio="1" ctrlrange="-0.7 0.9"/>
  </actuator>
</mujoco>
