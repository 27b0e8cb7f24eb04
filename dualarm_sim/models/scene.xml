<!--
  World for the dual-arm testbed. dualarm_sim/scene.py loads this file, attaches two copies of
  ur5e.xml under the prefixes "leader/" and "follower/", adds the load, the spring force sensor
  and the `home` keyframe, and sets integrator, timestep and gravity from the scenario.
-->
<mujoco model="dualarm">
  <compiler angle="radian" autolimits="true"/>
  <!-- energy: MuJoCo computes data.energy (potential incl. tendon springs, kinetic);
       contact off: the testbed models no contact, so the energy audit has no unknown terms. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag energy="enable" contact="disable"/>
  </option>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <worldbody>
    <light name="key" pos="0.5 -1.5 2.5" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
  </worldbody>
</mujoco>
