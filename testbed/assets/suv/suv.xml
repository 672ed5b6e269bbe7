<mujoco model="suv">
  <!--
    A mid-size SUV for lateral-control studies: a chassis on a free joint, four corners with
    suspension slide joints, steered front knuckles, and spinning wheels whose ellipsoid tyre geoms
    touch the road through frictionless (condim 1) contacts. The tangential tyre forces are not
    MuJoCo's: testbed/mujoco_plant.py applies Magic Formula forces at each contact every step.
    The numbers below are a nominal SUV; testbed/suv.py reshapes the model from a vehicle parameter
    set (mass, inertia, CG, track, wheel radius, suspension) through MjSpec.
  -->
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="suv">
      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0" material="body"/>
      </default>
      <default class="tyre">
        <!-- An ellipsoid gives one contact point with a plane, at the bottom of the tyre; a
             cylinder gives two rim contacts with an arbitrary frame. -->
        <geom type="ellipsoid" size="0.355 0.1125 0.355" contype="1" conaffinity="0" condim="1"
          friction="0.9 0.005 0.0001" group="3" density="0" rgba="0.1 0.1 0.1 0.3"/>
      </default>
      <default class="wheel_visual">
        <geom type="cylinder" size="0.355 0.1125" quat="0.7071068 0.7071068 0 0" contype="0"
          conaffinity="0" group="2" density="0" material="tyre"/>
      </default>
      <default class="suspension">
        <joint type="slide" axis="0 0 1" range="-0.09 0.09" stiffness="30000" damping="2400"
          springref="-0.127"/>
      </default>
      <default class="steer">
        <joint type="hinge" axis="0 0 1" range="-0.75 0.75" damping="0"/>
        <position kp="3000" kv="50" ctrlrange="-0.75 0.75"/>
      </default>
      <default class="spin">
        <joint type="hinge" axis="0 1 0" damping="0"/>
      </default>
      <default class="touch">
        <site type="sphere" size="0.39" group="4" rgba="0 0 0 0"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="body" rgba="0.75 0.12 0.1 1"/>
    <material name="glass" rgba="0.2 0.25 0.3 0.8"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
  </asset>

  <worldbody>
    <!-- The chassis frame sits at the vehicle's CG at static ride height, x forward, y left. -->
    <body name="chassis" pos="0 0 0.65" childclass="suv">
      <freejoint name="root"/>
      <inertial pos="-0.05 0 0.06" mass="1470" diaginertia="700 2200 2450"/>
      <geom name="body_lower" class="visual" size="2.25 0.9275 0.3" pos="-0.15 0 0.05"/>
      <geom name="body_upper" class="visual" size="1.5 0.88 0.25" pos="-0.4 0 0.6"
        material="glass"/>
      <site name="imu" pos="0 0 0" size="0.02" group="4"/>

      <body name="knuckle_fl" pos="1.17 0.785 -0.295">
        <inertial pos="0 0 0" mass="7.5" diaginertia="0.05 0.05 0.05"/>
        <joint name="suspension_fl" class="suspension"/>
        <joint name="steer_fl" class="steer"/>
        <body name="wheel_fl">
          <inertial pos="0 0 0" mass="17.5" diaginertia="0.7 1.2 0.7"/>
          <joint name="spin_fl" class="spin"/>
          <geom name="tyre_fl" class="tyre"/>
          <geom name="wheel_fl_visual" class="wheel_visual"/>
          <site name="touch_fl" class="touch"/>
        </body>
      </body>
      <body name="knuckle_fr" pos="1.17 -0.785 -0.295">
        <inertial pos="0 0 0" mass="7.5" diaginertia="0.05 0.05 0.05"/>
        <joint name="suspension_fr" class="suspension"/>
        <joint name="steer_fr" class="steer"/>
        <body name="wheel_fr">
          <inertial pos="0 0 0" mass="17.5" diaginertia="0.7 1.2 0.7"/>
          <joint name="spin_fr" class="spin"/>
          <geom name="tyre_fr" class="tyre"/>
          <geom name="wheel_fr_visual" class="wheel_visual"/>
          <site name="touch_fr" class="touch"/>
        </body>
      </body>
      <body name="knuckle_rl" pos="-1.48 0.785 -0.295">
        <inertial pos="0 0 0" mass="7.5" diaginertia="0.05 0.05 0.05"/>
        <joint name="suspension_rl" class="suspension"/>
        <body name="wheel_rl">
          <inertial pos="0 0 0" mass="17.5" diaginertia="0.7 1.2 0.7"/>
          <joint name="spin_rl" class="spin"/>
          <geom name="tyre_rl" class="tyre"/>
          <geom name="wheel_rl_visual" class="wheel_visual"/>
          <site name="touch_rl" class="touch"/>
        </body>
      </body>
      <body name="knuckle_rr" pos="-1.48 -0.785 -0.295">
        <inertial pos="0 0 0" mass="7.5" diaginertia="0.05 0.05 0.05"/>
        <joint name="suspension_rr" class="suspension"/>
        <body name="wheel_rr">
          <inertial pos="0 0 0" mass="17.5" diaginertia="0.7 1.2 0.7"/>
          <joint name="spin_rr" class="spin"/>
          <geom name="tyre_rr" class="tyre"/>
          <geom name="wheel_rr_visual" class="wheel_visual"/>
          <site name="touch_rr" class="touch"/>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- Anti-roll bars: one fixed tendon per axle, length = q_left - q_right (zero in heave), so
         that its stiffness resists only roll. testbed/suv.py sets the rates from the parameter
         set's roll gradient (README.md). -->
    <fixed name="antiroll_front" stiffness="23000" springlength="0 0">
      <joint joint="suspension_fl" coef="1"/>
      <joint joint="suspension_fr" coef="-1"/>
    </fixed>
    <fixed name="antiroll_rear" stiffness="12000" springlength="0 0">
      <joint joint="suspension_rl" coef="1"/>
      <joint joint="suspension_rr" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <position name="steer_fl" joint="steer_fl" class="steer"/>
    <position name="steer_fr" joint="steer_fr" class="steer"/>
  </actuator>

  <sensor>
    <!-- Normal load of each tyre: the sum of the normal forces of the contacts inside the site. -->
    <touch name="load_fl" site="touch_fl"/>
    <touch name="load_fr" site="touch_fr"/>
    <touch name="load_rl" site="touch_rl"/>
    <touch name="load_rr" site="touch_rr"/>
    <gyro name="imu_gyro" site="imu"/>
    <velocimeter name="imu_velocity" site="imu"/>
    <framequat name="imu_orientation" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
