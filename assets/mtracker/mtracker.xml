<!--
  MTracker (Poznan University of Technology), the robot of seed 003: wheel radius 25 mm,
  wheel base 145 mm. The paper gives only these and the 16 rad/s wheel-speed limit; body,
  masses and motor are assumptions, see README.md beside this file for every number and its
  source. Two castors: a rear one that carries load and a front one 2 mm above the floor
  that only catches forward pitching (hard braking), as on small two-wheel platforms with
  the axle near the middle. Frame: origin on the floor midway between the wheel contact
  points, x forward, z up.
  The motors here use the nominal values; formation_mj.scene rewrites them from
  formation_mj/physics/robots.py (with the voltage and torque scale of the run's conditions).
-->
<mujoco model="mtracker">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="mtracker">
      <geom contype="1" conaffinity="1" condim="3"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.5 0.5 0.5 0.3"/>
        <!-- Sphere wheels: one contact each, directly under the hub (see assets/README.md).
             Friction comes from the floor, which has the higher priority. -->
        <default class="wheel">
          <geom type="sphere" size="0.025" mass="0.05" density="0" priority="0"/>
        </default>
        <!-- The castor balls slide: their friction is the castor drag coefficient
             (Conditions.castor_friction); priority 2 makes it win over the floor's. -->
        <default class="castor">
          <geom type="sphere" size="0.006" priority="2" friction="0.05 0.005 0.0001"/>
        </default>
      </default>
      <default class="wheel_joint">
        <!-- armature: reflected rotor inertia J_rotor * gear^2 (README). -->
        <joint type="hinge" axis="0 1 0" armature="0.002" damping="0"/>
      </default>
      <default class="motor">
        <!-- Assumed 12 V gear motor: 1 N m stall, 20 rad/s no load at the wheel (README). -->
        <dcmotor nominal="12 1 20" ctrlrange="-12 12"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="mtracker" pos="0 0 0">
      <freejoint name="root"/>
      <!-- Whole robot minus the wheels (1.4 kg, on-board NUC included): uniform-box inertia
           of the 0.13 x 0.12 x 0.072 m chassis; centre of mass 12 mm behind the axle, so
           about 81 % of the weight rests on the wheels and the rest on the rear castor. -->
      <inertial pos="-0.012 0 0.045" mass="1.4" diaginertia="2.2848e-03 2.5765e-03 3.6517e-03"/>
      <geom name="chassis" class="collision" type="box" size="0.065 0.06 0.036" pos="-0.01 0 0.044"/>
      <geom name="chassis_visual" class="visual" type="box" size="0.065 0.06 0.036" pos="-0.01 0 0.044" rgba="0.55 0.1 0.1 1"/>
      <geom name="computer_visual" class="visual" type="box" size="0.058 0.056 0.001" pos="0 0 0.081" rgba="0.2 0.2 0.2 1"/>
      <geom name="standoff_left_visual" class="visual" type="cylinder" size="0.003 0.003" pos="-0.01 0.05 0.083" rgba="0.7 0.7 0.7 1"/>
      <geom name="standoff_right_visual" class="visual" type="cylinder" size="0.003 0.003" pos="-0.01 -0.05 0.083" rgba="0.7 0.7 0.7 1"/>
      <!-- Flat top plate that carries a payload: its upper face is 0.09 m above the floor. -->
      <body name="top_plate" pos="0 0 0.088">
        <geom name="top_plate" class="collision" type="box" size="0.07 0.07 0.002" rgba="0.9 0.9 0.9 0.5"/>
        <geom name="top_plate_visual" class="visual" type="box" size="0.07 0.07 0.002" rgba="0.85 0.85 0.85 1"/>
        <site name="top_plate" size="0.07 0.07 0.004" type="box" rgba="0 0 0 0"/>
      </body>
      <geom name="caster_rear" class="castor" pos="-0.06 0 0.006"/>
      <geom name="caster_front" class="castor" pos="0.045 0 0.008"/>
      <geom name="caster_rear_visual" class="visual" type="sphere" size="0.006" pos="-0.06 0 0.006" rgba="0.6 0.6 0.6 1"/>
      <geom name="caster_front_visual" class="visual" type="sphere" size="0.006" pos="0.045 0 0.008" rgba="0.6 0.6 0.6 1"/>
      <!-- Range-finder sites: a rangefinder measures along the site's +z axis. The side ones
           sit behind the wheels so that their rays pass clear of them. -->
      <site name="range_front" pos="0.055 0 0.05" zaxis="1 0 0" size="0.004"/>
      <site name="range_left" pos="-0.045 0.06 0.05" zaxis="0 1 0" size="0.004"/>
      <site name="range_right" pos="-0.045 -0.06 0.05" zaxis="0 -1 0" size="0.004"/>
      <camera name="camera" pos="0.056 0 0.07" xyaxes="0 -1 0 0 0 1" fovy="60"/>

      <body name="left_wheel_link" pos="0 0.0725 0.025">
        <joint name="left_wheel" class="wheel_joint"/>
        <geom name="left_wheel" class="wheel"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.025 0.006" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="left_hub_visual" class="visual" type="box" size="0.018 0.0065 0.003" rgba="0.9 0.9 0.9 1"/>
      </body>
      <body name="right_wheel_link" pos="0 -0.0725 0.025">
        <joint name="right_wheel" class="wheel_joint"/>
        <geom name="right_wheel" class="wheel"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.025 0.006" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="right_hub_visual" class="visual" type="box" size="0.018 0.0065 0.003" rgba="0.9 0.9 0.9 1"/>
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
