<!-- The EuRoC Vicon-room scene around the toa5g quadrotor. Base-station markers are moved from
     code (model.site_pos) and hidden (alpha 0) when a layout uses fewer of them. -->
<mujoco model="toa5g_scene">
  <include file="quadrotor.xml"/>

  <statistic center="0 0 1.5" extent="6"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="-130" elevation="-25"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             width="512" height="512" mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid"/>
    <!-- Vicon-room flight volume (about 8 m x 8.4 m x 4 m), drawn as a transparent box. -->
    <geom name="room" type="box" pos="0 0 2" size="4 4.2 2" contype="0" conaffinity="0"
          group="1" rgba="0.6 0.8 1 0.06"/>
    <site name="bs_0" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_1" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_2" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_3" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_4" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_5" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_6" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
    <site name="bs_7" pos="0 0 0" size="0.25" rgba="1 0.2 0.2 0"/>
  </worldbody>

  <keyframe>
    <!-- Hover at 1 m: each rotor commands and delivers a quarter of the weight (mass from the compiled model). -->
    <key name="hover" qpos="0 0 1 1 0 0 0" ctrl="2.4525 2.4525 2.4525 2.4525" act="2.4525 2.4525 2.4525 2.4525"/>
  </keyframe>
</mujoco>
