<mujoco model="cartpole_rig scene">
  <include file="cartpole_rig.xml"/>

  <statistic center="0 0 -0.1" extent="1.0"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="-10"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0 -1 1.5" dir="0 1 -1"/>
    <!-- rod_length + 0.1 m below the rail (twin/model.py moves it with rod_length). -->
    <geom name="floor" type="plane" pos="0 0 -0.6" size="2 2 0.05" material="grid" contype="0"
          conaffinity="0"/>
    <camera name="front" pos="0 -2.0 0.45" xyaxes="1 0 0 0 0.2 1"/>
  </worldbody>
</mujoco>
