<?xml version="1.0"?>
<!--
  arm7: a 7-DOF spatial arm with the kinematic parameters of the KUKA LBR iiwa 7 R800,
  drawn with primitive shapes only (no meshes). Written for fltve-lab; see assets/README.md.

  Source of the parameters: KUKA Roboter GmbH, "LBR iiwa 7 R800" specification / technical
  data sheet: base to shoulder (axis A2) 0.340 m, shoulder to elbow (A2 to A4) 0.400 m,
  elbow to wrist (A4 to A6) 0.400 m, wrist to flange (A6 to flange) 0.126 m; axis ranges
  A1 ±170°, A2 ±120°, A3 ±170°, A4 ±120°, A5 ±170°, A6 ±120°, A7 ±175°; maximum axis
  speeds 98, 98, 100, 130, 140, 180, 180 °/s; maximum torques 176, 176, 110, 110, 110, 40,
  40 N·m.

  Frames: at q = 0 the arm stands straight up the base z axis and every joint frame is a pure
  translation of the previous one. Axes alternate z, y, z, -y, z, y, z (roll, pitch, roll, ...).
  The heights of joints A1, A3, A5 and A7 along their own axes are chosen for looks; they
  do not change the kinematics. End-effector frame: "ee" at the flange, 1.266 m above the
  base at q = 0 (0.34 + 0.4 + 0.4 + 0.126).
-->
<robot name="arm7">
  <material name="orange"><color rgba="1.0 0.45 0.05 1"/></material>
  <material name="grey"><color rgba="0.62 0.64 0.67 1"/></material>
  <material name="dark"><color rgba="0.18 0.18 0.20 1"/></material>

  <link name="base_link">
    <visual><origin xyz="0 0 0.01"/><geometry><box size="0.3 0.3 0.02"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.085"/><geometry><cylinder radius="0.09" length="0.13"/></geometry><material name="grey"/></visual>
  </link>

  <link name="link1">
    <visual><origin xyz="0 0 0.08"/><geometry><cylinder radius="0.075" length="0.16"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.15"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="176" velocity="1.71042266695"/>
  </joint>

  <link name="link2">
    <visual><origin rpy="1.57079632679 0 0"/><geometry><cylinder radius="0.075" length="0.17"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.065" length="0.2"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.19"/><axis xyz="0 1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="176" velocity="1.71042266695"/>
  </joint>

  <link name="link3">
    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.065" length="0.2"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="110" velocity="1.74532925199"/>
  </joint>

  <link name="link4">
    <visual><origin rpy="1.57079632679 0 0"/><geometry><cylinder radius="0.07" length="0.15"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.06" length="0.2"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 -1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="110" velocity="2.26892802759"/>
  </joint>

  <link name="link5">
    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.06" length="0.2"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="110" velocity="2.44346095279"/>
  </joint>

  <link name="link6">
    <visual><origin rpy="1.57079632679 0 0"/><geometry><cylinder radius="0.06" length="0.13"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.05" length="0.06"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="40" velocity="3.14159265359"/>
  </joint>

  <link name="link7">
    <visual><origin xyz="0 0 0.033"/><geometry><cylinder radius="0.045" length="0.066"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0 0 0.06"/><axis xyz="0 0 1"/>
    <limit lower="-3.05432619099" upper="3.05432619099" effort="40" velocity="3.14159265359"/>
  </joint>

  <link name="ee">
    <visual><geometry><sphere radius="0.025"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link7"/><child link="ee"/>
    <origin xyz="0 0 0.066"/>
  </joint>
</robot>
