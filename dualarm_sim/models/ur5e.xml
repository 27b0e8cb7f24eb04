<!--
  UR5e-class 6-DOF industrial arm, built from published parameters only (no meshes).

  Sources
  [UR-DH]  Universal Robots, "DH parameters for calculations of kinematics and dynamics"
           (UR support article, UR5e table): standard DH
             d     = (0.1625, 0, 0, 0.1333, 0.0997, 0.0996) m
             a     = (0, -0.425, -0.3922, 0, 0, 0) m
             alpha = (pi/2, 0, 0, pi/2, -pi/2, 0) rad
           link masses (3.761, 8.058, 2.846, 1.37, 1.3, 0.365) kg and centres of mass in the
           DH link frames (0,-0.02561,0.00193), (0.2125,0,0.11336), (0.15,0,0.0265),
           (0,-0.0018,0.01634), (0,0.0018,0.01634), (0,0,-0.001159) m.
  [UR-SPEC] Universal Robots, UR5e technical specifications: joint working range +-360 deg,
           joint torque limits 150 N m (base, shoulder, elbow; size-3 joints) and
           28 N m (wrist 1-3; size-1 joints).
  [MENAGERIE] MuJoCo Menagerie, universal_robots_ur5e/ur5e.xml: armature 0.1 kg m^2 on every
           joint (reflected rotor inertia), the value common UR5e models use.

  How the MJCF encodes the DH table. Body i carries link i; its frame is DH frame i-1 rotated
  by joint i about its z axis. The child body i+1 therefore sits at pos = (a_i, 0, d_i) with
  quat = Rx(alpha_i), so body i+1's frame is DH frame i. A centre of mass c_i given in DH frame i
  is placed in body i at (a_i, 0, d_i) + Rx(alpha_i) c_i. tests/test_arm_model.py checks the
  compiled forward kinematics against the DH product at random joint angles.

  Inertias. UR publishes no inertia tensors. Each link is approximated as a solid cylinder of the
  published mass about its centre of mass: I_axis = m r^2 / 2, I_perp = m (3 r^2 + l^2) / 12,
  with (radius r, length l, axis in the body frame):
    shoulder (0.06, 0.15, y = joint-2 axis), upper arm (0.06, 0.425, x = along the link),
    forearm (0.045, 0.3922, x), wrist 1 (0.045, 0.12, y = joint-5 axis),
    wrist 2 (0.045, 0.12, y = joint-6 axis), wrist 3 (0.045, 0.04, z = flange normal).
  Radii follow the UR5e's joint housings (size 3: ~0.06 m, size 1: ~0.045 m); lengths are the
  DH link lengths. The compiled numbers are printed by `dualarm info`.

  Joint friction. UR publishes no joint friction figures; the stated value is 0 (the paper's
  ideal, MuJoCo's default frictionloss). model.joint_frictionloss sets dry friction on every
  joint of both arms; the monitor books it as constraint power.

  Geoms are visual only (contype=conaffinity=0): the testbed models no contact, so every power
  term in the energy audit is a known one.
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur5e">
      <!-- [MENAGERIE] armature; damping is a scene parameter (default 0, the paper's ideal) -->
      <joint axis="0 0 1" armature="0.1" damping="0" range="-6.2832 6.2832" actuatorgravcomp="true"/>
      <!-- torque motors: ctrl is joint torque [N m]; the joint's actuatorfrcrange clamps the total -->
      <motor gear="1" ctrllimited="false"/>
      <default class="size3">
        <joint actuatorfrcrange="-150 150"/>  <!-- [UR-SPEC] -->
      </default>
      <default class="size1">
        <joint actuatorfrcrange="-28 28"/>    <!-- [UR-SPEC] -->
      </default>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="ur5e">
      <geom class="visual" type="cylinder" size="0.075 0.04" pos="0 0 0.04" rgba="0.2 0.2 0.2 1"/>
      <!-- link 1: d1 = 0.1625, alpha1 = pi/2 -->
      <body name="shoulder_link">
        <joint name="shoulder_pan" class="size3"/>
        <!-- [UR-DH] c1 = (0,-0.02561,0.00193) in DH frame 1 -> (0,-0.00193,0.13689) here -->
        <inertial pos="0 -0.00193 0.13689" mass="3.761" diaginertia="0.0104368 0.0067698 0.0104368"/>
        <geom class="visual" fromto="0 0 0.06 0 0 0.1625" size="0.06" rgba="0.5 0.6 0.7 1"/>
        <body name="upper_arm_link" pos="0 0 0.1625" quat="0.70710678 0.70710678 0 0">
          <!-- link 2: a2 = -0.425 -->
          <joint name="shoulder_lift" class="size3"/>
          <!-- [UR-DH] c2 = (0.2125,0,0.11336) in DH frame 2 -> (-0.2125,0,0.11336) here -->
          <inertial pos="-0.2125 0 0.11336" mass="8.058" diaginertia="0.0145044 0.128542 0.128542"/>
          <geom class="visual" fromto="0 0 0.13 -0.425 0 0.13" size="0.054" rgba="0.5 0.6 0.7 1"/>
          <geom class="visual" fromto="0 0 0 0 0 0.13" size="0.06" rgba="0.3 0.3 0.35 1"/>
          <body name="forearm_link" pos="-0.425 0 0">
            <!-- link 3: a3 = -0.3922 -->
            <joint name="elbow" class="size3"/>
            <!-- [UR-DH] c3 = (0.15,0,0.0265) in DH frame 3 -> (-0.2422,0,0.0265) here -->
            <inertial pos="-0.2422 0 0.0265" mass="2.846" diaginertia="0.00288157 0.037922 0.037922"/>
            <geom class="visual" fromto="0 0 0.03 -0.3922 0 0.03" size="0.04" rgba="0.5 0.6 0.7 1"/>
            <body name="wrist_1_link" pos="-0.3922 0 0">
              <!-- link 4: d4 = 0.1333, alpha4 = pi/2 -->
              <joint name="wrist_1" class="size1"/>
              <!-- [UR-DH] c4 = (0,-0.0018,0.01634) in DH frame 4 -> (0,-0.01634,0.1315) here -->
              <inertial pos="0 -0.01634 0.1315" mass="1.37" diaginertia="0.00233756 0.00138713 0.00233756"/>
              <geom class="visual" fromto="0 0 0.03 0 0 0.1333" size="0.04" rgba="0.3 0.3 0.35 1"/>
              <body name="wrist_2_link" pos="0 0 0.1333" quat="0.70710678 0.70710678 0 0">
                <!-- link 5: d5 = 0.0997, alpha5 = -pi/2 -->
                <joint name="wrist_2" class="size1"/>
                <!-- [UR-DH] c5 = (0,0.0018,0.01634) in DH frame 5 -> (0,0.01634,0.0979) here -->
                <inertial pos="0 0.01634 0.0979" mass="1.3" diaginertia="0.00221813 0.00131625 0.00221813"/>
                <geom class="visual" fromto="0 0 0 0 0 0.0997" size="0.04" rgba="0.5 0.6 0.7 1"/>
                <body name="wrist_3_link" pos="0 0 0.0997" quat="0.70710678 -0.70710678 0 0">
                  <!-- link 6: d6 = 0.0996 -->
                  <joint name="wrist_3" class="size1"/>
                  <!-- [UR-DH] c6 = (0,0,-0.001159) in DH frame 6 -> (0,0,0.098441) here -->
                  <inertial pos="0 0 0.098441" mass="0.365" diaginertia="0.000233448 0.000233448 0.000369562"/>
                  <geom class="visual" fromto="0 0 0 0 0 0.0996" size="0.04" rgba="0.3 0.3 0.35 1"/>
                  <!-- tool flange = DH frame 6 -->
                  <site name="tool" pos="0 0 0.0996" size="0.01" rgba="1 0.5 0 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="ur5e" name="shoulder_pan" joint="shoulder_pan"/>
    <motor class="ur5e" name="shoulder_lift" joint="shoulder_lift"/>
    <motor class="ur5e" name="elbow" joint="elbow"/>
    <motor class="ur5e" name="wrist_1" joint="wrist_1"/>
    <motor class="ur5e" name="wrist_2" joint="wrist_2"/>
    <motor class="ur5e" name="wrist_3" joint="wrist_3"/>
  </actuator>
</mujoco>
