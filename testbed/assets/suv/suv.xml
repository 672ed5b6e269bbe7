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
    <material name="body" rgba="0.78 0.16 0.12 1" specular="0.5" shininess="0.6"/>
    <material name="glass" rgba="0.12 0.16 0.22 1" specular="0.8" shininess="0.9"/>
    <material name="trim" rgba="0.12 0.12 0.13 1"/>
    <material name="tyre" rgba="0.05 0.05 0.05 1"/>
    <material name="rim" rgba="0.75 0.76 0.78 1" specular="0.6"/>
    <material name="headlight" rgba="1 0.97 0.85 1" emission="0.8"/>
    <material name="taillight" rgba="0.85 0.04 0.04 1" emission="0.5"/>
  </asset>

  <worldbody>
    <!-- The chassis frame sits at the vehicle's CG at static ride height, x forward, y left. -->
    <body name="chassis" pos="0 0 0.65" childclass="suv">
      <freejoint name="root"/>
      <inertial pos="-0.05 0 0.06" mass="1470" diaginertia="700 2200 2450"/>
      <!-- The visual body (testbed/plant/suv_visual.py sizes it from the parameter set): massless,
           no contacts, group 2. Lower body in pieces that leave an arch over each wheel,
           glasshouse, windscreen and roof, mirrors, lights. -->
      <geom name="body_centre" class="visual" material="body" size="0.9167 0.9275 0.3392" pos="-0.155 0 -0.009025"/>
      <geom name="body_nose" class="visual" material="body" size="0.2584 0.9275 0.3392" pos="1.837 0 -0.009025"/>
      <geom name="body_tail" class="visual" material="body" size="0.2584 0.9275 0.3392" pos="-2.147 0 -0.009025"/>
      <geom name="arch_top_front" class="visual" material="body" size="0.4083 0.9275 0.1051" pos="1.17 0 0.2251"/>
      <geom name="wheelhouse_front" class="visual" material="trim" size="0.4083 0.6425 0.2341" pos="1.17 0 -0.1141"/>
      <geom name="arch_top_rear" class="visual" material="body" size="0.4083 0.9275 0.1051" pos="-1.48 0 0.2251"/>
      <geom name="wheelhouse_rear" class="visual" material="trim" size="0.4083 0.6425 0.2341" pos="-1.48 0 -0.1141"/>
      <geom name="bumper_front" class="visual" material="trim" size="0.125 0.8875 0.11" pos="2.02 0 -0.2983"/>
      <geom name="bumper_rear" class="visual" material="trim" size="0.125 0.8875 0.11" pos="-2.33 0 -0.2983"/>
      <geom name="grille" class="visual" material="trim" size="0.0175 0.5194 0.1992" pos="2.092 0 0.05097"/>
      <geom name="glasshouse" class="visual" material="glass" size="1.333 0.8575 0.3249" pos="-0.9525 0 0.6551"/>
      <geom name="roof" class="visual" material="body" size="1.333 0.8375 0.03" pos="-0.9525 0 1.01"/>
      <geom name="windscreen" class="visual" material="glass" size="0.41 0.8575 0.02" pos="0.6141 0 0.6429" quat="0.8971702 0 0.441685 0"/>
      <geom name="mirror_left" class="visual" material="body" size="0.06 0.09 0.07" pos="0.73 0.9675 0.3602"/>
      <geom name="headlight_left" class="visual" material="headlight" size="0.0175 0.15 0.055" pos="2.092 0.7175 0.2452"/>
      <geom name="taillight_left" class="visual" material="taillight" size="0.0175 0.11 0.09" pos="-2.403 0.7875 0.2202"/>
      <geom name="mirror_right" class="visual" material="body" size="0.06 0.09 0.07" pos="0.73 -0.9675 0.3602"/>
      <geom name="headlight_right" class="visual" material="headlight" size="0.0175 0.15 0.055" pos="2.092 -0.7175 0.2452"/>
      <geom name="taillight_right" class="visual" material="taillight" size="0.0175 0.11 0.09" pos="-2.403 -0.7875 0.2202"/>
      <!-- The collision hull (testbed/plant/suv.py sizes it as the body's bounding box): massless
           (the chassis's inertia is explicit), group 3; contype and conaffinity 2 make it touch
           other cars' hulls only, never the road or a tyre, so a car alone has no contact more. -->
      <geom name="hull" type="box" size="2.4 0.93 0.55" pos="-0.155 0 0.25" contype="2"
        conaffinity="2" condim="3" group="3" density="0" rgba="0.9 0.6 0.1 0.2"/>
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
          <geom name="rim_fl" class="visual" type="cylinder" material="rim" size="0.2201 0.06825 0" pos="0 0.05625 0" quat="0.7071068 0.7071068 0 0"/>
          <geom name="spoke_a_fl" class="visual" material="rim" size="0.213 0.008 0.02485" pos="0 0.1245 0"/>
          <geom name="spoke_b_fl" class="visual" material="rim" size="0.02485 0.008 0.213" pos="0 0.1245 0"/>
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
          <geom name="rim_fr" class="visual" type="cylinder" material="rim" size="0.2201 0.06825 0" pos="0 -0.05625 0" quat="0.7071068 0.7071068 0 0"/>
          <geom name="spoke_a_fr" class="visual" material="rim" size="0.213 0.008 0.02485" pos="0 -0.1245 0"/>
          <geom name="spoke_b_fr" class="visual" material="rim" size="0.02485 0.008 0.213" pos="0 -0.1245 0"/>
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
          <geom name="rim_rl" class="visual" type="cylinder" material="rim" size="0.2201 0.06825 0" pos="0 0.05625 0" quat="0.7071068 0.7071068 0 0"/>
          <geom name="spoke_a_rl" class="visual" material="rim" size="0.213 0.008 0.02485" pos="0 0.1245 0"/>
          <geom name="spoke_b_rl" class="visual" material="rim" size="0.02485 0.008 0.213" pos="0 0.1245 0"/>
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
          <geom name="rim_rr" class="visual" type="cylinder" material="rim" size="0.2201 0.06825 0" pos="0 -0.05625 0" quat="0.7071068 0.7071068 0 0"/>
          <geom name="spoke_a_rr" class="visual" material="rim" size="0.213 0.008 0.02485" pos="0 -0.1245 0"/>
          <geom name="spoke_b_rr" class="visual" material="rim" size="0.02485 0.008 0.213" pos="0 -0.1245 0"/>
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
