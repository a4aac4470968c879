<!-- The robot on an empty concrete floor: for viewing and asset tests. -->
<mujoco model="relock_robot_scene">
  <include file="robot.xml"/>

  <statistic center="0 0 1" extent="2.5"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.5 0.5 0.5" rgb2="0.45 0.45 0.45"
             width="512" height="512" mark="edge" markrgb="0.3 0.3 0.3"/>
    <material name="rf_concrete" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="rf_concrete" group="3"/>
  </worldbody>
</mujoco>
