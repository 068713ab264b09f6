<!-- Scene for the CRR arm (menagerie style: the robot file plus floor and light). -->
<mujoco model="crr_arm_scene">
  <include file="crr_arm.xml"/>
  <statistic center="-0.15 0 0.45" extent="0.6"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="-10"/>
  </visual>
  <worldbody>
    <light pos="0 -1 1.5" dir="0 1 -1" directional="true" castshadow="false"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="floor"/>
  </worldbody>
</mujoco>
