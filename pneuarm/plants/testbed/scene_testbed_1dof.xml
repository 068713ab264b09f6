<mujoco model="testbed_1dof scene">
  <include file="testbed_1dof.xml"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/>
    <global azimuth="90" elevation="-20"/>
  </visual>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.05" material="floor" contype="0" conaffinity="0"/>
  </worldbody>
</mujoco>
