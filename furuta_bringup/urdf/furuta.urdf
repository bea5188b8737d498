<?xml version="1.0"?>
<!--
  The Furuta pendulum of the paper's rig, for viewers (Foxglove, RViz) and for anyone who
  wants the rig as a robot. Joint names are those of joint_states: `arm` (phi, about the
  vertical motor axis) and `pendulum` (theta, about the arm's long axis, 0 = upright).

  Only ratios of the model's constants are fixed by the linear model (2); the rest is
  assumed. With D = J0 J1 - c^2 (furuta_core.model, torque in V: 1 torque unit per V):
    a23 = -c G / D = -11, a43 = J0 G / D = 33, b21 = J1 / D = 45, b41 = -c / D = -29
  give, in those units, J0 = 0.02830, J1 = 0.01464, c = m l r = 0.009434, G = m g l = 0.3793.
  Scale-free, and so physical (g = 9.81 m/s^2):
    equivalent pendulum length J1 / (m l) = g J1 / G = 0.3786 m
    arm radius r = (c / J1) (J1 / (m l))   = 0.2440 m   (pendulum pivot to motor axis)
    J0 / J1 = 1.933
  Assumed (not identifiable from (2)):
    - the pendulum is a uniform slender rod (the model's assumption: no inertia about its
      own long axis): length L = 1.5 x 0.3786 = 0.5679 m, centre of mass l = L/2 = 0.2840 m,
      J1 = m L^2/3 about the pivot;
    - its mass m = 0.1 kg. Then the torque per volt is k = J1[kg m^2] / J1[V s^2] =
      0.01075 / 0.01464 = 0.7344 N m/V (10 V = 7.34 N m; Fc = 0.21 V = 0.154 N m), and
      J0 = k 0.02830 = 0.02078 kg m^2, of which the pendulum at the tip is m r^2 = 0.00595;
    - the rest of J0, 0.01483 kg m^2 (arm, hub, motor rotor), is an equivalent uniform
      rod of length r: mass 3 x 0.01483 / r^2 = 0.7474 kg;
    - the pendulum pivot lies on the arm's axis at its tip; the pillar (base) is 0.30 m
      tall and fixed (its mass plays no part).
  Sign of theta: positive theta tilts the pendulum towards +phi (the model's coupling
  c cos(theta) > 0, b41 < 0: accelerating the arm towards +phi tips the pendulum back), so
  the pendulum joint turns about -x of the arm frame.
  docs/viewer.md explains these choices; tests/graph/test_viewer.py recomputes a23, a43
  and b41/b21 from the masses and lengths below.
-->
<robot name="furuta_pendulum">
  <material name="base_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="arm_blue"><color rgba="0.15 0.40 0.80 1"/></material>
  <material name="pendulum_orange"><color rgba="0.95 0.55 0.10 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.30"/></geometry>
      <material name="base_grey"/>
    </visual>
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0158" ixy="0" ixz="0" iyy="0.0158" iyz="0" izz="0.0016"/>
    </inertial>
  </link>

  <!-- phi: the motor turns the arm about the vertical axis at the top of the pillar -->
  <joint name="arm" type="revolute">
    <parent link="base_link"/>
    <child link="arm_link"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-3.5 rad: the driver's cut-off (limits.phi_max); 10 V x 0.7344 N m/V; the
         tachometer reads +-10 rad/s; Coulomb friction Fc = 0.21 V x 0.7344 N m/V -->
    <limit lower="-3.5" upper="3.5" effort="7.344" velocity="10.0"/>
    <dynamics damping="0.0" friction="0.1542"/>
  </joint>

  <!-- arm, hub and motor rotor as one uniform rod along +x, from the axis to the pivot -->
  <link name="arm_link">
    <visual>
      <origin xyz="0.122 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.006" length="0.244"/></geometry>
      <material name="arm_blue"/>
    </visual>
    <inertial>
      <!-- m r^2 / 12 about the centre: m r^2 / 3 = 0.01483 kg m^2 about the motor axis -->
      <origin xyz="0.122 0 0" rpy="0 0 0"/>
      <mass value="0.7474"/>
      <inertia ixx="0.0000135" ixy="0" ixz="0" iyy="0.003708" iyz="0" izz="0.003708"/>
    </inertial>
  </link>

  <!-- theta: the pendulum turns about the arm's long axis at its tip; 0 = upright.
       Hanging down is theta = +-pi; the potentiometer reads +-pi/4 only. -->
  <joint name="pendulum" type="revolute">
    <parent link="arm_link"/>
    <child link="pendulum_link"/>
    <origin xyz="0.244 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="0.0" velocity="50.0"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <!-- uniform slender rod, 0.1 kg, 0.5679 m, along +z from the pivot -->
  <link name="pendulum_link">
    <visual>
      <origin xyz="0 0 0.28395" rpy="0 0 0"/>
      <geometry><cylinder radius="0.004" length="0.5679"/></geometry>
      <material name="pendulum_orange"/>
    </visual>
    <inertial>
      <!-- m L^2 / 12 about the centre: m L^2 / 3 = 0.01075 kg m^2 about the pivot; about
           its own axis only what a 4 mm rod has (8e-7, neglected by the model) -->
      <origin xyz="0 0 0.28395" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0026876" ixy="0" ixz="0" iyy="0.0026876" iyz="0" izz="0.0000008"/>
    </inertial>
  </link>
</robot>
