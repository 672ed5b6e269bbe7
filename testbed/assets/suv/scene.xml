<mujoco model="suv scene">
  <include file="suv.xml"/>

  <statistic center="20 0 1" extent="30"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
    <global azimuth="-130" elevation="-20" offwidth="1280" offheight="720"/>
    <map znear="0.05" zfar="500"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512"
      height="3072"/>
    <material name="asphalt" rgba="0.22 0.22 0.24 1" reflectance="0"/>
    <material name="marking" rgba="0.95 0.95 0.95 1"/>
    <material name="verge" rgba="0.3 0.45 0.25 1"/>
  </asset>

  <default>
    <default class="marking">
      <geom type="box" contype="0" conaffinity="0" group="1" material="marking"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 50" dir="0 0 -1" directional="true"/>
    <!-- The road surface: the only geom the tyres touch. -->
    <geom name="road" type="plane" size="0 0 0.05" contype="0" conaffinity="1" condim="1"
      friction="0.9 0.005 0.0001" material="asphalt"/>
    <!-- Lane markings of a twin four-lane road, visual only. The reference path starts at y = 0,
         in the centre of the second lane from the left edge of the right-hand carriageway; lanes
         are 3.75 m wide, the median 2 m (testbed/road.py). testbed/suv.py redraws them for the
         path of a run. -->
    <geom name="right_edge_0" class="marking" size="130 0.1 0.002" pos="100 5.625 0.002"/>
    <geom name="right_lane_1" class="marking" size="130 0.075 0.002" pos="100 1.875 0.002"/>
    <geom name="right_lane_2" class="marking" size="130 0.075 0.002" pos="100 -1.875 0.002"/>
    <geom name="right_lane_3" class="marking" size="130 0.075 0.002" pos="100 -5.625 0.002"/>
    <geom name="right_edge_4" class="marking" size="130 0.1 0.002" pos="100 -9.375 0.002"/>
    <geom name="left_edge_0" class="marking" size="130 0.1 0.002" pos="100 7.625 0.002"/>
    <geom name="left_lane_1" class="marking" size="130 0.075 0.002" pos="100 11.375 0.002"/>
    <geom name="left_lane_2" class="marking" size="130 0.075 0.002" pos="100 15.125 0.002"/>
    <geom name="left_lane_3" class="marking" size="130 0.075 0.002" pos="100 18.875 0.002"/>
    <geom name="left_edge_4" class="marking" size="130 0.1 0.002" pos="100 22.625 0.002"/>
  </worldbody>
</mujoco>
