<!-- A single-cylinder pendulum lifting a load (pneuarm issue 16; not in the thesis).
     Every number is assumed: a small aluminium arm with a 1 kg load at 0.40 m, driven by one
     pivoting cylinder (models/pendulum_actuators.toml) pinned 60 mm from the hinge and to the
     frame 150 mm below it. The arm swings in the world x-z plane; q = 0 is horizontal, q > 0 up. -->
<mujoco model="pendulum">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <camera name="front" pos="0.15 -1.3 0.55" xyaxes="1 0 0 0 0 1"/>
    <light pos="0 -1 1.5" dir="0 1 -0.8" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.25 0.3 0.35 1" contype="0" conaffinity="0"/>
    <body name="frame" pos="0 0 0.6">
      <!-- assumed: a rigid post holding the hinge and the cylinder's rear pivot -->
      <geom name="post" type="capsule" fromto="0 0 -0.6 0 0 0" size="0.015" rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0"/>
      <site name="hinge" pos="0 0 0" size="0.008"/>
      <site name="pivot" pos="0 0 -0.15" size="0.008"/>
      <body name="arm" pos="0 0 0">
        <!-- mechanical range of the hinge: the cylinder's stroke sets the end stops inside it -->
        <joint name="shoulder" type="hinge" axis="0 -1 0" range="-60 60" damping="0.01"/>
        <!-- assumed: 0.3 kg, 0.40 m aluminium bar (uniform), COM at its middle -->
        <geom name="bar" type="capsule" fromto="0 0 0 0.4 0 0" size="0.012" mass="0.3" rgba="0.24 0.43 0.78 1" contype="0" conaffinity="0"/>
        <!-- assumed: the 1 kg load to lift, a steel block at the tip -->
        <geom name="load" type="box" pos="0.4 0 0" size="0.025 0.025 0.025" mass="1.0" rgba="0.6 0.4 0.2 1" contype="0" conaffinity="0"/>
        <site name="pin" pos="0.06 0 0" size="0.008"/>
        <site name="tip" pos="0.4 0 0" size="0.008"/>
      </body>
    </body>
  </worldbody>
</mujoco>
