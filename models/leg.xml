<!-- A two-joint pneumatic leg (pneuarm issue 16; not in the thesis): a thigh and a shank hanging
     from a fixed hip (a test-stand leg, foot in the air), each joint driven by one pivoting
     cylinder (models/leg_actuators.toml). Every number is assumed: a small-robot leg of
     0.35 m segments, 1.0 kg thigh, 0.6 kg shank, 0.4 kg foot. The leg swings in the world x-z
     plane; hip q > 0 swings it forward (+x), knee q > 0 flexes the shank backward. -->
<mujoco model="leg">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0"/>
    <site size="0.008"/>
  </default>
  <worldbody>
    <camera name="front" pos="0.05 -2.0 0.65" xyaxes="1 0 0 0 0 1"/>
    <light pos="0 -1 2" dir="0 1 -0.8" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.25 0.3 0.35 1"/>
    <body name="stand" pos="0 0 1.0">
      <!-- assumed: a rigid test stand holding the hip and the hip cylinder's rear pivot -->
      <geom name="stand" type="box" size="0.06 0.03 0.02" pos="-0.04 0 0.06" rgba="0.5 0.5 0.5 1"/>
      <site name="hip_pivot" pos="-0.10 0 0.05"/>
      <body name="thigh">
        <joint name="hip" type="hinge" axis="0 -1 0" range="-45 70" damping="0.01"/>
        <!-- assumed: 1.0 kg thigh (tube, motor-free: the cylinders are light), COM mid-segment -->
        <geom name="thigh" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.02" mass="1.0" rgba="0.24 0.43 0.78 1"/>
        <site name="hip" pos="0 0 0"/>
        <site name="thigh_pin" pos="0 0 -0.12"/>
        <site name="knee_pivot" pos="-0.04 0 -0.10"/>
        <site name="knee" pos="0 0 -0.35"/>
        <body name="shank" pos="0 0 -0.35">
          <joint name="knee" type="hinge" axis="0 1 0" range="-10 110" damping="0.01"/>
          <!-- assumed: 0.6 kg shank and a 0.4 kg foot at its end -->
          <geom name="shank" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.016" mass="0.6" rgba="0.35 0.6 0.35 1"/>
          <geom name="foot" type="box" pos="0.03 0 -0.37" size="0.06 0.03 0.02" mass="0.4" rgba="0.6 0.4 0.2 1"/>
          <site name="shank_pin" pos="-0.04 0 -0.08"/>
          <site name="ankle" pos="0 0 -0.35"/>
          <site name="foot_tip" pos="0.09 0 -0.37"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
