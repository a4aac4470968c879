<!--
  ReLock inventory robot: a differential-drive base with a 2 m mast carrying four circularly
  polarised UHF RFID patch antennas (sites antenna_1..antenna_4) and a lidar (site lidar).

  Frames: base x forward, y left, z up; the base frame sits on the floor midway between the
  wheel contact points, so a site's z in the base frame is its height above the floor.
  Antenna sites: +z = boresight, +x = the patch's in-plane reference axis (horizontal).
  The default mounts match the paper's robot (0.63, 1.07, 1.53, 1.93 m, left side); the
  scenario may regenerate them (sim.world.build). Tilts: +30, +15, -15, -30 deg (see README).

  Geom groups: visual 2, collision 4 (group 3 is reserved for radio-relevant world geoms).
-->
<mujoco model="relock_robot">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast" timestep="0.01" cone="elliptic" impratio="10"/>

  <default>
    <default class="relock_robot">
      <joint damping="0.01" armature="0.01"/>
      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="4" friction="1.0 0.005 0.0001" solref="0.005 1"/>
        <default class="caster">
          <geom type="sphere" size="0.03" condim="1" priority="1" friction="0 0 0"/>
        </default>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="0 1 0" damping="0.05"/>
      </default>
      <default class="antenna_site">
        <site type="box" size="0.1 0.1 0.005" group="5" rgba="0.9 0.5 0.1 0.6"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="robot_body" rgba="0.2 0.22 0.25 1"/>
    <material name="robot_wheel" rgba="0.05 0.05 0.05 1"/>
    <material name="robot_mast" rgba="0.7 0.7 0.72 1"/>
    <material name="robot_antenna" rgba="0.92 0.92 0.88 1"/>
    <material name="robot_lidar" rgba="0.1 0.3 0.7 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="relock_robot">
      <freejoint name="base_free"/>
      <inertial pos="0 0 0.15" mass="25" diaginertia="0.9 1.1 1.4"/>
      <geom name="chassis_visual" class="visual" size="0.25 0.18 0.075" pos="0 0 0.12"
            material="robot_body"/>
      <geom name="chassis_collision" class="collision" type="box" size="0.25 0.18 0.075"
            pos="0 0 0.12"/>
      <geom name="mast_visual" class="visual" size="0.025 0.025 0.9" pos="0 0 1.1"
            material="robot_mast"/>
      <geom name="mast_collision" class="collision" type="box" size="0.025 0.025 0.9"
            pos="0 0 1.1" density="0"/>
      <geom name="lidar_visual" class="visual" type="cylinder" size="0.04 0.035" pos="0.1 0 0.45"
            material="robot_lidar"/>
      <geom name="lidar_post_visual" class="visual" type="cylinder" size="0.015 0.12"
            pos="0.1 0 0.3" material="robot_mast"/>
      <site name="lidar" pos="0.1 0 0.45" size="0.01" group="5"/>

      <geom name="antenna_1_panel" class="visual" size="0.1 0.1 0.015" pos="0 0.06 0.63"
            xyaxes="1 0 0 0 0.5 -0.866025" material="robot_antenna"/>
      <site name="antenna_1" class="antenna_site" pos="0 0.06 0.63"
            xyaxes="1 0 0 0 0.5 -0.866025"/>
      <geom name="antenna_2_panel" class="visual" size="0.1 0.1 0.015" pos="0 0.06 1.07"
            xyaxes="1 0 0 0 0.258819 -0.965926" material="robot_antenna"/>
      <site name="antenna_2" class="antenna_site" pos="0 0.06 1.07"
            xyaxes="1 0 0 0 0.258819 -0.965926"/>
      <geom name="antenna_3_panel" class="visual" size="0.1 0.1 0.015" pos="0 0.06 1.53"
            xyaxes="1 0 0 0 -0.258819 -0.965926" material="robot_antenna"/>
      <site name="antenna_3" class="antenna_site" pos="0 0.06 1.53"
            xyaxes="1 0 0 0 -0.258819 -0.965926"/>
      <geom name="antenna_4_panel" class="visual" size="0.1 0.1 0.015" pos="0 0.06 1.93"
            xyaxes="1 0 0 0 -0.5 -0.866025" material="robot_antenna"/>
      <site name="antenna_4" class="antenna_site" pos="0 0.06 1.93"
            xyaxes="1 0 0 0 -0.5 -0.866025"/>

      <body name="left_wheel" pos="0 0.21 0.08">
        <joint name="left_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0018 0.0032 0.0018"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.08 0.02"
              euler="1.5707963 0 0" material="robot_wheel"/>
        <geom name="left_wheel_collision" class="collision" type="sphere" size="0.08"
              euler="1.5707963 0 0"/>
      </body>
      <body name="right_wheel" pos="0 -0.21 0.08">
        <joint name="right_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0018 0.0032 0.0018"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.08 0.02"
              euler="1.5707963 0 0" material="robot_wheel"/>
        <geom name="right_wheel_collision" class="collision" type="sphere" size="0.08"
              euler="1.5707963 0 0"/>
      </body>
      <body name="front_caster" pos="0.2 0 0.03">
        <geom name="front_caster_collision" class="caster"/>
        <geom name="front_caster_visual" class="visual" type="sphere" size="0.03"
              material="robot_wheel"/>
      </body>
      <body name="rear_caster" pos="-0.2 0 0.03">
        <geom name="rear_caster_collision" class="caster"/>
        <geom name="rear_caster_visual" class="visual" type="sphere" size="0.03"
              material="robot_wheel"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="left_wheel" joint="left_wheel" kv="8" ctrlrange="-10 10"
              forcerange="-60 60"/>
    <velocity name="right_wheel" joint="right_wheel" kv="8" ctrlrange="-10 10"
              forcerange="-60 60"/>
  </actuator>

  <sensor>
    <jointpos name="left_wheel_encoder" joint="left_wheel"/>
    <jointpos name="right_wheel_encoder" joint="right_wheel"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0 1 0 0 0 0 0" ctrl="0 0"/>
  </keyframe>
</mujoco>
