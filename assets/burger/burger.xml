<!--
  TurtleBot3 Burger (ROBOTIS), written from its specifications: see README.md beside this
  file for every number and its source. Frame: origin on the floor midway between the
  wheel contact points, x forward, z up.
  The motors here use the nominal values; formation_mj.scene rewrites them from
  formation_mj/physics/robots.py (with the voltage and torque scale of the run's conditions).
-->
<mujoco model="burger">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="burger">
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
        <!-- The castor ball slides: its friction is the castor drag coefficient
             (Conditions.castor_friction); priority 2 makes it win over the floor's. -->
        <default class="castor">
          <geom type="sphere" size="0.005" priority="2" friction="0.05 0.005 0.0001"/>
        </default>
      </default>
      <default class="wheel_joint">
        <!-- armature: reflected rotor inertia J_rotor * gear^2 (README); it also keeps the
             light wheel's dynamics well conditioned. -->
        <joint type="hinge" axis="0 1 0" armature="0.0067" damping="0"/>
      </default>
      <default class="motor">
        <dcmotor nominal="11.1 1.4 5.969026042" ctrlrange="-11.1 11.1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="burger" pos="0 0 0">
      <freejoint name="root"/>
      <!-- Chassis mass and inertia of the whole robot minus the wheels (0.9 kg), centre of
           mass a little behind the axle (battery at the rear). -->
      <inertial pos="-0.032 0 0.08" mass="0.9" diaginertia="0.0045 0.0045 0.0035"/>
      <geom name="chassis" class="collision" type="box" size="0.069 0.069 0.07" pos="-0.032 0 0.105"/>
      <geom name="chassis_visual" class="visual" type="box" size="0.069 0.069 0.07" pos="-0.032 0 0.105" rgba="0.15 0.15 0.15 1"/>
      <geom name="lidar_visual" class="visual" type="cylinder" size="0.035 0.01" pos="-0.032 0 0.18" rgba="0.2 0.2 0.2 1"/>
      <!-- Flat top plate that carries a payload: its upper face is 0.192 m above the floor. -->
      <body name="top_plate" pos="-0.032 0 0.19">
        <geom name="top_plate" class="collision" type="box" size="0.07 0.07 0.002" rgba="0.9 0.9 0.9 0.5"/>
        <geom name="top_plate_visual" class="visual" type="box" size="0.07 0.07 0.002" rgba="0.85 0.85 0.85 1"/>
        <site name="top_plate" size="0.07 0.07 0.004" type="box" rgba="0 0 0 0"/>
      </body>
      <geom name="caster" class="castor" pos="-0.081 0 0.005"/>
      <geom name="caster_visual" class="visual" type="sphere" size="0.005" pos="-0.081 0 0.005" rgba="0.6 0.6 0.6 1"/>
      <!-- Range-finder sites: a rangefinder measures along the site's +z axis. -->
      <site name="range_front" pos="0.04 0 0.1" zaxis="1 0 0" size="0.005"/>
      <site name="range_left" pos="-0.032 0.07 0.1" zaxis="0 1 0" size="0.005"/>
      <site name="range_right" pos="-0.032 -0.07 0.1" zaxis="0 -1 0" size="0.005"/>
      <camera name="camera" pos="0.03 0 0.15" xyaxes="0 -1 0 0 0 1" fovy="60"/>

      <body name="left_wheel_link" pos="0 0.08 0.033">
        <joint name="left_wheel" class="wheel_joint"/>
        <geom name="left_wheel" class="wheel"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.033 0.009" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="left_hub_visual" class="visual" type="box" size="0.025 0.0095 0.004" rgba="0.9 0.9 0.9 1"/>
      </body>
      <body name="right_wheel_link" pos="0 -0.08 0.033">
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
