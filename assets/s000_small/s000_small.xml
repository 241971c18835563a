<!--
  The small two-wheel robot of seed 000 (Table 1: R = 0.02 m, L = 0.09 m). The paper gives
  only the kinematic numbers; the body, masses and motor are assumptions, see README.md beside
  this file for every number and its source. One rear castor carries load; a front castor
  1.5 mm above the floor only catches forward pitching (without it the light robot trips
  over its front edge when a full-speed command reverses). Frame: origin on the floor midway
  between the wheel contact points, x forward, z up.
  The motors here use the nominal values; formation_mj.scene rewrites them from
  formation_mj/physics/robots.py (with the voltage and torque scale of the run's conditions).
-->
<mujoco model="s000_small">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="s000_small">
      <geom contype="1" conaffinity="1" condim="3"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.5 0.5 0.5 0.3"/>
        <!-- Sphere wheels: one contact each, directly under the hub (see assets/README.md).
             Friction comes from the floor, which has the higher priority. -->
        <default class="wheel">
          <geom type="sphere" size="0.02" mass="0.01" density="0" priority="0"/>
        </default>
        <!-- The castor ball slides: its friction is the castor drag coefficient
             (Conditions.castor_friction); priority 2 makes it win over the floor's. -->
        <default class="castor">
          <geom type="sphere" size="0.004" priority="2" friction="0.05 0.005 0.0001"/>
        </default>
      </default>
      <default class="wheel_joint">
        <!-- armature: reflected rotor inertia J_rotor * gear^2 (README). -->
        <joint type="hinge" axis="0 1 0" armature="2e-05" damping="0"/>
      </default>
      <default class="motor">
        <!-- Assumed 6 V micro gear motor: 0.08 N m stall, 60 rad/s no load (README). -->
        <dcmotor nominal="6 0.08 60" ctrlrange="-6 6"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="s000_small" pos="0 0 0">
      <freejoint name="root"/>
      <!-- Whole robot minus the wheels (0.28 kg): uniform-box inertia of the 0.08 x 0.07 x
           0.042 m chassis; centre of mass 8 mm behind the axle at axle height (battery at the
           bottom), so about 79 % of the weight rests on the wheels, the rest on the rear
           castor. -->
      <inertial pos="-0.008 0 0.02" mass="0.28" diaginertia="1.5549e-04 1.9047e-04 2.6367e-04"/>
      <geom name="chassis" class="collision" type="box" size="0.04 0.035 0.021" pos="-0.005 0 0.029"/>
      <geom name="chassis_visual" class="visual" type="box" size="0.04 0.035 0.021" pos="-0.005 0 0.029" rgba="0.2 0.3 0.5 1"/>
      <geom name="standoff_left_visual" class="visual" type="cylinder" size="0.003 0.003" pos="-0.005 0.03 0.053" rgba="0.7 0.7 0.7 1"/>
      <geom name="standoff_right_visual" class="visual" type="cylinder" size="0.003 0.003" pos="-0.005 -0.03 0.053" rgba="0.7 0.7 0.7 1"/>
      <!-- Flat top plate that carries a payload: its upper face is 0.06 m above the floor. -->
      <body name="top_plate" pos="0 0 0.058">
        <geom name="top_plate" class="collision" type="box" size="0.04 0.04 0.002" rgba="0.9 0.9 0.9 0.5"/>
        <geom name="top_plate_visual" class="visual" type="box" size="0.04 0.04 0.002" rgba="0.85 0.85 0.85 1"/>
        <site name="top_plate" size="0.04 0.04 0.004" type="box" rgba="0 0 0 0"/>
      </body>
      <geom name="caster_rear" class="castor" pos="-0.035 0 0.004"/>
      <geom name="caster_front" class="castor" pos="0.03 0 0.0055"/>
      <geom name="caster_rear_visual" class="visual" type="sphere" size="0.004" pos="-0.035 0 0.004" rgba="0.6 0.6 0.6 1"/>
      <geom name="caster_front_visual" class="visual" type="sphere" size="0.004" pos="0.03 0 0.0055" rgba="0.6 0.6 0.6 1"/>
      <!-- Range-finder sites: a rangefinder measures along the site's +z axis. The side ones
           sit behind the wheels so that their rays pass clear of them. -->
      <site name="range_front" pos="0.035 0 0.03" zaxis="1 0 0" size="0.003"/>
      <site name="range_left" pos="-0.03 0.035 0.03" zaxis="0 1 0" size="0.003"/>
      <site name="range_right" pos="-0.03 -0.035 0.03" zaxis="0 -1 0" size="0.003"/>
      <camera name="camera" pos="0.036 0 0.045" xyaxes="0 -1 0 0 0 1" fovy="60"/>

      <body name="left_wheel_link" pos="0 0.045 0.02">
        <joint name="left_wheel" class="wheel_joint"/>
        <geom name="left_wheel" class="wheel"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.02 0.004" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="left_hub_visual" class="visual" type="box" size="0.015 0.0045 0.003" rgba="0.9 0.9 0.9 1"/>
      </body>
      <body name="right_wheel_link" pos="0 -0.045 0.02">
        <joint name="right_wheel" class="wheel_joint"/>
        <geom name="right_wheel" class="wheel"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.02 0.004" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="right_hub_visual" class="visual" type="box" size="0.015 0.0045 0.003" rgba="0.9 0.9 0.9 1"/>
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
