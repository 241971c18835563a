<!-- Default floor: a flat plane with a checker texture (motion shows in videos) and one
     light. Its friction is the floor-wheel friction; priority 1 makes it the value used for
     wheel contacts (formation_mj.physics.scene overrides it from Conditions.floor_friction).
     Its size, 50 m x 50 m (half sizes 25 25), is the arena: MuJoCo collides with a plane as
     if it were infinite and only draws it this big, so the plausibility monitor
     (formation_mj.physics.monitor) treats a robot past the edge as having left the arena
     (formation_mj.physics.world.ARENA_HALF_SIZE; the scene builder writes it from there). -->
<mujoco model="floor">
  <!-- Default physics settings of the project (formation_mj.conditions.Conditions); implicitfast
       integrates the motors' back-EMF damping implicitly, so light wheels stay stable. -->
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10" iterations="20"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global offwidth="1280" offheight="960"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.38" rgb2="0.42 0.44 0.48"
             width="300" height="300" mark="edge" markrgb="0.5 0.5 0.55"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 5" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" size="25 25 0.05" material="grid" priority="1" friction="1 0.005 0.0001"/>
  </worldbody>
</mujoco>
