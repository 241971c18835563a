<!--
  TurtleBot3 Waffle Pi class (ROBOTIS), written from its specifications and the ROBOTIS
  URDF layout: see README.md beside this file for every number and its source. Frame: origin
  on the floor midway between the wheel contact points, x forward, z up. The drive wheels
  are near the front, the two ball castors at the rear.
  The motors here use the nominal values; formation_mj.scene rewrites them from
  formation_mj/physics/robots.py (with the voltage and torque scale of the run's conditions).
-->
<mujoco model="waffle_pi">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="waffle_pi">
      <geom contype="1" conaffinity="1" condim="3"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.5 0.5 0.5 0.3"/>
        <!-- Sphere wheels: one contact each, directly under the hub (a cylinder gives two
             contacts that alternate and chatter; see assets/README.md). Friction comes from
             the floor, which has the higher priority. -->
        <default class="wheel">
          <geom type="sphere" size="0.033" mass="0.05" density="0" priority="0"/>
        </default>
        <!-- The castor balls slide: their friction is the castor drag coefficient
             (Conditions.castor_friction); priority 2 makes it win over the floor's. -->
        <default class="castor">
          <geom type="sphere" size="0.005" priority="2" friction="0.05 0.005 0.0001"/>
        </default>
      </default>
      <default class="wheel_joint">
        <!-- armature: reflected rotor inertia J_rotor * gear^2 (README). -->
        <joint type="hinge" axis="0 1 0" armature="0.0045" damping="0"/>
      </default>
      <default class="motor">
        <!-- XM430-W210 at 11.1 V: 2.7 N m stall, 70 rpm = 7.330382858 rad/s no load. -->
        <dcmotor nominal="11.1 2.7 7.330382858" ctrlrange="-11.1 11.1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="waffle_pi" pos="0 0 0">
      <freejoint name="root"/>
      <!-- Whole robot minus the wheels (1.7 kg): uniform-box inertia of the 0.281 x 0.266 x
           0.094 m chassis; centre of mass 4 cm behind the axle (battery mid-chassis), so
           about 79 % of the weight rests on the wheels. -->
      <inertial pos="-0.04 0 0.06" mass="1.7" diaginertia="0.011276 0.012438 0.021210"/>
      <geom name="chassis" class="collision" type="box" size="0.1405 0.133 0.046" pos="-0.064 0 0.058"/>
      <geom name="chassis_visual" class="visual" type="box" size="0.1405 0.133 0.046" pos="-0.064 0 0.058" rgba="0.15 0.15 0.15 1"/>
      <geom name="lidar_visual" class="visual" type="cylinder" size="0.035 0.012" pos="-0.064 0 0.12" rgba="0.2 0.2 0.2 1"/>
      <geom name="camera_visual" class="visual" type="box" size="0.0075 0.015 0.0135" pos="0.07 0 0.098" rgba="0.1 0.1 0.3 1"/>
      <geom name="standoff_front_left_visual" class="visual" type="cylinder" size="0.004 0.0165" pos="0.056 0.12 0.1205" rgba="0.7 0.7 0.7 1"/>
      <geom name="standoff_front_right_visual" class="visual" type="cylinder" size="0.004 0.0165" pos="0.056 -0.12 0.1205" rgba="0.7 0.7 0.7 1"/>
      <geom name="standoff_rear_left_visual" class="visual" type="cylinder" size="0.004 0.0165" pos="-0.184 0.12 0.1205" rgba="0.7 0.7 0.7 1"/>
      <geom name="standoff_rear_right_visual" class="visual" type="cylinder" size="0.004 0.0165" pos="-0.184 -0.12 0.1205" rgba="0.7 0.7 0.7 1"/>
      <!-- Flat top plate that carries a payload: its upper face is 0.141 m above the floor. -->
      <body name="top_plate" pos="-0.064 0 0.139">
        <geom name="top_plate" class="collision" type="box" size="0.13 0.13 0.002" rgba="0.9 0.9 0.9 0.5"/>
        <geom name="top_plate_visual" class="visual" type="box" size="0.13 0.13 0.002" rgba="0.85 0.85 0.85 1"/>
        <site name="top_plate" size="0.13 0.13 0.004" type="box" rgba="0 0 0 0"/>
      </body>
      <geom name="caster_left" class="castor" pos="-0.177 0.064 0.005"/>
      <geom name="caster_right" class="castor" pos="-0.177 -0.064 0.005"/>
      <geom name="caster_left_visual" class="visual" type="sphere" size="0.005" pos="-0.177 0.064 0.005" rgba="0.6 0.6 0.6 1"/>
      <geom name="caster_right_visual" class="visual" type="sphere" size="0.005" pos="-0.177 -0.064 0.005" rgba="0.6 0.6 0.6 1"/>
      <!-- Range-finder sites: a rangefinder measures along the site's +z axis. -->
      <site name="range_front" pos="0.0765 0 0.06" zaxis="1 0 0" size="0.005"/>
      <site name="range_left" pos="-0.064 0.133 0.06" zaxis="0 1 0" size="0.005"/>
      <site name="range_right" pos="-0.064 -0.133 0.06" zaxis="0 -1 0" size="0.005"/>
      <camera name="camera" pos="0.078 0 0.1" xyaxes="0 -1 0 0 0 1" fovy="62"/>

      <body name="left_wheel_link" pos="0 0.1435 0.033">
        <joint name="left_wheel" class="wheel_joint"/>
        <geom name="left_wheel" class="wheel"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.033 0.009" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="left_hub_visual" class="visual" type="box" size="0.025 0.0095 0.004" rgba="0.9 0.9 0.9 1"/>
      </body>
      <body name="right_wheel_link" pos="0 -0.1435 0.033">
        <joint name="right_wheel" class="wheel_joint"/>
        <geom name="right_wheel" class="wheel"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.033 0.009" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="right_hub_visual" class="visual" type="box" size="0.025 0.0095 0.004" rgba="0.9 0.9 0.9 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <dcmotor name="left_wheel_motor" class="motor" joint="left_wheel"/>
    <dcmotor name="right_wheel_motor" class="motor" joint="right_wheel"/>
  </actuator>

  <!-- No sensors: formation_mj reads the state from qpos/qvel, which are current after
       mj_step, while sensors are computed at the start of a step and lag it by one
       (assets/README.md). The scene builder adds the rangefinders and payload contact
       sensors that runs read. -->

  <keyframe>
    <key name="home" qpos="0 0 0 1 0 0 0 0 0"/>
  </keyframe>
</mujoco>
