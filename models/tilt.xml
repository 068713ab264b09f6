<!-- A tilting tray lifted by one cylinder (pneuarm issue 28, docs/your_robot.md's example of a
     robot that starts at a pose and moves onto a target; not in the thesis). Every number is
     assumed: a 0.30 m aluminium tray hinged at its back edge, carrying a 2 kg box, lifted by a
     20 mm bore cylinder (models/tilt_actuators.toml) pinned 0.10 m along the tray and to the
     base 0.15 m below the hinge. The tray tilts in the world x-z plane; q = 0 is level, q > 0 up. -->
<mujoco model="tilt">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0"/>
    <site size="0.008"/>
  </default>
  <worldbody>
    <camera name="front" pos="0.12 -1.1 0.35" xyaxes="1 0 0 0 0 1"/>
    <light pos="0 -1 1.5" dir="0 1 -0.8" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.25 0.3 0.35 1"/>
    <body name="base" pos="0 0 0.3">
      <!-- assumed: a rigid base holding the hinge and the cylinder's rear pivot -->
      <geom name="base" type="box" size="0.15 0.04 0.01" pos="0.1 0 -0.16" rgba="0.5 0.5 0.5 1"/>
      <site name="hinge" pos="0 0 0"/>
      <site name="base_pivot" pos="0.12 0 -0.15"/>
      <body name="tray">
        <!-- mechanical range of the hinge: the cylinder's stroke sets the end stops inside it -->
        <joint name="tilt" type="hinge" axis="0 -1 0" range="-20 40" damping="0.01"/>
        <!-- assumed: a 0.5 kg, 0.30 m tray (uniform), its centre of mass at its middle -->
        <geom name="tray" type="box" size="0.15 0.05 0.005" pos="0.15 0 0" mass="0.5" rgba="0.24 0.43 0.78 1"/>
        <!-- assumed: the 2 kg box the tray lifts, 0.20 m from the hinge -->
        <geom name="box" type="box" size="0.04 0.04 0.03" pos="0.2 0 0.035" mass="2.0" rgba="0.6 0.4 0.2 1"/>
        <site name="tray_pin" pos="0.1 0 0"/>
        <site name="box_top" pos="0.2 0 0.065"/>
      </body>
    </body>
  </worldbody>
</mujoco>
