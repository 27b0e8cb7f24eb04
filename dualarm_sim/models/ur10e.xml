<!--
  UR10e-class 6-DOF industrial arm, built from published parameters only (no meshes). Same
  construction as ur5e.xml (read its header first); only the numbers differ.

  Sources
  [UR-DH]  Universal Robots, "DH parameters for calculations of kinematics and dynamics"
           (UR support article, UR10e table): standard DH
             d     = (0.1807, 0, 0, 0.17415, 0.11985, 0.11655) m
             a     = (0, -0.6127, -0.57155, 0, 0, 0) m
             alpha = (pi/2, 0, 0, pi/2, -pi/2, 0) rad
           link masses (7.369, 13.051, 3.989, 2.1, 1.98, 0.615) kg and centres of mass in the
           DH link frames (0.021,0,0.027), (0.38,0,0.158), (0.24,0,0.068), (0,0.007,0.018),
           (0,0.007,0.018), (0,0,-0.026) m, as reproduced by P. Corke's Robotics Toolbox for
           Python (roboticstoolbox/models/DH/UR10e.py, "mass data, no inertia available").
  [UR-SPEC] Universal Robots, UR10e technical specifications: joint working range +-360 deg,
           joint torque limits 330 N m (base, shoulder; size-4 joints), 150 N m (elbow; size 3)
           and 56 N m (wrist 1-3; size 2), the values Menagerie-style UR10e models use.
  [MENAGERIE] MuJoCo Menagerie, universal_robots_ur10e/ur10e.xml: armature 0.1 kg m^2 on every
           joint (the scene overrides it with model.armature, as for the UR5e).

  How the MJCF encodes the DH table: exactly as in ur5e.xml. Body i+1 sits at pos = (a_i, 0, d_i)
  with quat = Rx(alpha_i) in body i; a centre of mass c_i given in DH frame i is placed in body i
  at (a_i, 0, d_i) + Rx(alpha_i) c_i. tests/test_arm_model.py checks the compiled forward
  kinematics and centres of mass against the DH product at random joint angles.

  Inertias. UR publishes no inertia tensors. Each link is a solid cylinder of the published mass
  about its centre of mass: I_axis = m r^2 / 2, I_perp = m (3 r^2 + l^2) / 12, with (radius r,
  length l, axis in the body frame):
    shoulder (0.075, 0.18, y = joint-2 axis), upper arm (0.075, 0.6127, x = along the link),
    forearm (0.06, 0.57155, x), wrist 1 (0.05, 0.12, y = joint-5 axis),
    wrist 2 (0.05, 0.12, y = joint-6 axis), wrist 3 (0.05, 0.04, z = flange normal).
  Radii follow the UR10e's joint housings (size 4: ~0.075 m, size 3: ~0.06 m, size 2: ~0.05 m);
  lengths are the DH link lengths (shoulder: ~d1). Values are written to 6 significant digits.

  Joint friction. UR publishes no joint friction figures; the stated value is 0 (the paper's
  ideal, MuJoCo's default frictionloss). model.joint_frictionloss sets dry friction on every
  joint of both arms; the monitor books it as constraint power.

  Geoms are visual only (contype=conaffinity=0).
-->
<mujoco model="ur10e">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur10e">
      <!-- [MENAGERIE] armature; damping is a scene parameter (default 0, the paper's ideal) -->
      <joint axis="0 0 1" armature="0.1" damping="0" range="-6.2832 6.2832" actuatorgravcomp="true"/>
      <!-- torque motors: ctrl is joint torque [N m]; the joint's actuatorfrcrange clamps the total -->
      <motor gear="1" ctrllimited="false"/>
      <default class="size4">
        <joint actuatorfrcrange="-330 330"/>  <!-- [UR-SPEC] -->
      </default>
      <default class="size3">
        <joint actuatorfrcrange="-150 150"/>  <!-- [UR-SPEC] -->
      </default>
      <default class="size2">
        <joint actuatorfrcrange="-56 56"/>    <!-- [UR-SPEC] -->
      </default>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="ur10e">
      <geom class="visual" type="cylinder" size="0.095 0.04" pos="0 0 0.04" rgba="0.2 0.2 0.2 1"/>
      <!-- link 1: d1 = 0.1807, alpha1 = pi/2 -->
      <body name="shoulder_link">
        <joint name="shoulder_pan" class="size4"/>
        <!-- [UR-DH] c1 = (0.021,0,0.027) in DH frame 1 -> (0.021,-0.027,0.1807) here -->
        <inertial pos="0.021 -0.027 0.1807" mass="7.369" diaginertia="0.030259 0.0207253 0.030259"/>
        <geom class="visual" fromto="0 0 0.06 0 0 0.1807" size="0.075" rgba="0.5 0.6 0.7 1"/>
        <body name="upper_arm_link" pos="0 0 0.1807" quat="0.70710678 0.70710678 0 0">
          <!-- link 2: a2 = -0.6127 -->
          <joint name="shoulder_lift" class="size4"/>
          <!-- [UR-DH] c2 = (0.38,0,0.158) in DH frame 2 -> (-0.2327,0,0.158) here -->
          <inertial pos="-0.2327 0 0.158" mass="13.051" diaginertia="0.0367059 0.426633 0.426633"/>
          <geom class="visual" fromto="0 0 0.176 -0.6127 0 0.176" size="0.065" rgba="0.5 0.6 0.7 1"/>
          <geom class="visual" fromto="0 0 0 0 0 0.176" size="0.075" rgba="0.3 0.3 0.35 1"/>
          <body name="forearm_link" pos="-0.6127 0 0">
            <!-- link 3: a3 = -0.57155 -->
            <joint name="elbow" class="size3"/>
            <!-- [UR-DH] c3 = (0.24,0,0.068) in DH frame 3 -> (-0.33155,0,0.068) here -->
            <inertial pos="-0.33155 0 0.068" mass="3.989" diaginertia="0.0071802 0.11218 0.11218"/>
            <geom class="visual" fromto="0 0 0.04 -0.57155 0 0.04" size="0.05" rgba="0.5 0.6 0.7 1"/>
            <body name="wrist_1_link" pos="-0.57155 0 0">
              <!-- link 4: d4 = 0.17415, alpha4 = pi/2 -->
              <joint name="wrist_1" class="size2"/>
              <!-- [UR-DH] c4 = (0,0.007,0.018) in DH frame 4 -> (0,-0.018,0.18115) here -->
              <inertial pos="0 -0.018 0.18115" mass="2.1" diaginertia="0.0038325 0.002625 0.0038325"/>
              <geom class="visual" fromto="0 0 0.04 0 0 0.17415" size="0.045" rgba="0.3 0.3 0.35 1"/>
              <body name="wrist_2_link" pos="0 0 0.17415" quat="0.70710678 0.70710678 0 0">
                <!-- link 5: d5 = 0.11985, alpha5 = -pi/2 -->
                <joint name="wrist_2" class="size2"/>
                <!-- [UR-DH] c5 = (0,0.007,0.018) in DH frame 5 -> (0,0.018,0.11285) here -->
                <inertial pos="0 0.018 0.11285" mass="1.98" diaginertia="0.0036135 0.002475 0.0036135"/>
                <geom class="visual" fromto="0 0 0 0 0 0.11985" size="0.045" rgba="0.5 0.6 0.7 1"/>
                <body name="wrist_3_link" pos="0 0 0.11985" quat="0.70710678 -0.70710678 0 0">
                  <!-- link 6: d6 = 0.11655 -->
                  <joint name="wrist_3" class="size2"/>
                  <!-- [UR-DH] c6 = (0,0,-0.026) in DH frame 6 -> (0,0,0.09055) here -->
                  <inertial pos="0 0 0.09055" mass="0.615" diaginertia="0.000466375 0.000466375 0.00076875"/>
                  <geom class="visual" fromto="0 0 0 0 0 0.11655" size="0.045" rgba="0.3 0.3 0.35 1"/>
                  <!-- tool flange = DH frame 6 -->
                  <site name="tool" pos="0 0 0.11655" size="0.01" rgba="1 0.5 0 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="ur10e" name="shoulder_pan" joint="shoulder_pan"/>
    <motor class="ur10e" name="shoulder_lift" joint="shoulder_lift"/>
    <motor class="ur10e" name="elbow" joint="elbow"/>
    <motor class="ur10e" name="wrist_1" joint="wrist_1"/>
    <motor class="ur10e" name="wrist_2" joint="wrist_2"/>
    <motor class="ur10e" name="wrist_3" joint="wrist_3"/>
  </actuator>
</mujoco>
