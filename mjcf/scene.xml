<!-- Scene for hrp4_mjx: HRP-4, a flat floor (the only geom the soles collide with),
     a light and a tracking camera for headless rendering. -->
<mujoco model="hrp4_scene">
  <include file="hrp4.xml"/>

  <statistic center="0 0 0.6" extent="1.6"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="140" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="grid" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="grid" texture="grid" texuniform="true" texrepeat="5 5" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light pos="0 0 3.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3"/>
    <camera name="track" mode="trackcom" pos="2.2 -2.2 1.2" xyaxes="0.707 0.707 0 -0.25 0.25 0.935"/>
  </worldbody>
</mujoco>
