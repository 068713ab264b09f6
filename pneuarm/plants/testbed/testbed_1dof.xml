<!--
  1-DoF pneumatic testbed of thesis §3.3 (Fig. 12): a cart on an air bearing (frictionless
  slide), pushed by the piston rod of a double-acting cylinder, and an electrodynamic shaker
  connected to the cart by a stinger (threaded plastic rod) with a force sensor.
  Horizontal, SI units. The numbers here are the defaults of pneuarm.params.TestbedParams;
  pneuarm.plants.testbed.plant.build_testbed_mjcf() rewrites them from the parameter set in use (the
  parameter set is the source of truth; tests/test_testbed.py checks this file agrees with it).
  The piston force (valve + chambers, pneuarm.pneumatics) enters as the control of the motor
  `piston_force`; friction of the cylinder seals (eq. 12) is applied by the co-simulation.
-->
<mujoco model="testbed_1dof">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0002" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <default class="axis">
      <joint type="slide" axis="1 0 0" damping="0" armature="0"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>

  <visual>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.25 0.25 0.25" specular="0 0 0"/>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.55 0.65" rgb2="0.1 0.1 0.12" width="32" height="512"/>
    <!-- the floor look of pneuarm.plants.scene (a test keeps them equal); the renderers draw the plane -->
    <texture name="floor" type="2d" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="floor" texture="floor" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 1" castshadow="false"/>
    <light name="key" pos="0 -0.8 0.8" dir="0 0.7 -0.7" directional="true" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <!-- a front view of the cart, cylinder and shaker, 20 deg from above -->
    <camera name="front" pos="0.04 -0.47 0.24" xyaxes="1 0 0 0 0.342 0.940" fovy="45"/>
    <geom name="rail" class="visual" type="box" pos="0.15 0 0.02" size="0.25 0.03 0.01" rgba="0.5 0.5 0.5 1"/>
    <body name="barrel" pos="-0.12 0 0.08">
      <geom name="barrel" class="visual" type="cylinder" size="0.018 0.04" euler="0 1.5708 0" rgba="0.7 0.7 0.75 1"/>
    </body>
    <body name="cart" pos="0 0 0.08">
      <joint name="cart_x" class="axis" range="0 0.0508"/>
      <inertial pos="0 0 0" mass="3.0" diaginertia="0.005 0.005 0.005"/>
      <geom name="cart" class="visual" type="box" size="0.04 0.04 0.03" rgba="0.2 0.4 0.8 1"/>
      <geom name="rod" class="visual" type="cylinder" size="0.004 0.05" pos="-0.07 0 0" euler="0 1.5708 0" rgba="0.8 0.8 0.8 1"/>
      <site name="piston_site" pos="-0.04 0 0"/>
      <site name="stinger_cart" pos="0.04 0 0"/>
      <site name="push_cart" pos="0 0 0.03"/>  <!-- where a scenario's [[pushes]] on link "cart" act -->
    </body>
    <body name="shaker" pos="0.2 0 0.08">
      <joint name="shaker_x" class="axis" range="-0.1 0.1"/>
      <inertial pos="0 0 0" mass="0.3" diaginertia="0.0005 0.0005 0.0005"/>
      <geom name="shaker" class="visual" type="cylinder" size="0.03 0.03" euler="0 1.5708 0" rgba="0.3 0.3 0.3 1"/>
      <site name="stinger_shaker" pos="-0.03 0 0"/>
    </body>
  </worldbody>

  <tendon>
    <!-- stinger: length = shaker_x - cart_x; a linear spring-damper while engaged -->
    <fixed name="stinger" stiffness="1000000" damping="20" springlength="0">
      <joint joint="cart_x" coef="-1"/>
      <joint joint="shaker_x" coef="1"/>
    </fixed>
  </tendon>

  <actuator>
    <motor name="piston_force" joint="cart_x" ctrlrange="-5000 5000"/>
    <!-- shaker: PD position servo (method 1 of §4.1.3) and pure force source (method 2) -->
    <general name="shaker_servo" joint="shaker_x" gainprm="300000" biastype="affine" biasprm="0 -300000 -2000" ctrlrange="-0.1 0.1" forcerange="-400 400"/>
    <motor name="shaker_force" joint="shaker_x" ctrlrange="-400 400"/>
  </actuator>

  <sensor>
    <jointpos name="cart_x" joint="cart_x"/>
    <jointvel name="cart_v" joint="cart_x"/>
    <tendonpos name="stinger_length" tendon="stinger"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0.0254 0"/>
  </keyframe>
</mujoco>
