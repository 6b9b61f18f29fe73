<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820, written for baornn_torch from the arm's published kinematic facts:
  joint axes z, y, z, -y, z, y, z; base->A2 0.36 m, A2->A4 0.42 m, A4->A6 0.40 m, A6->flange 0.126 m
  (flange at z = 1.306 m with all joints at zero); position limits +-170, +-120, +-170, +-120, +-170,
  +-120, +-175 deg; velocity limits 85, 85, 100, 75, 130, 135, 135 deg/s.
  Links are plain cylinders; masses and inertias are nominal placeholders (kinematics only).
  The surgical tool is NOT part of this file: baornn_torch adds it from config.
-->
<robot name="iiwa14">
  <link name="iiwa_link_0">
    <visual><origin xyz="0 0 0.07875"/><geometry><cylinder length="0.1575" radius="0.09"/></geometry></visual>
  </link>
  <link name="iiwa_link_1">
    <visual><origin xyz="0 0 0.10125"/><geometry><cylinder length="0.2025" radius="0.07"/></geometry></visual>
  </link>
  <link name="iiwa_link_2">
    <visual><origin xyz="0 0 0.10225"/><geometry><cylinder length="0.2045" radius="0.07"/></geometry></visual>
  </link>
  <link name="iiwa_link_3">
    <visual><origin xyz="0 0 0.10775"/><geometry><cylinder length="0.2155" radius="0.065"/></geometry></visual>
  </link>
  <link name="iiwa_link_4">
    <visual><origin xyz="0 0 0.09225"/><geometry><cylinder length="0.1845" radius="0.065"/></geometry></visual>
  </link>
  <link name="iiwa_link_5">
    <visual><origin xyz="0 0 0.10775"/><geometry><cylinder length="0.2155" radius="0.06"/></geometry></visual>
  </link>
  <link name="iiwa_link_6">
    <visual><origin xyz="0 0 0.0405"/><geometry><cylinder length="0.081" radius="0.055"/></geometry></visual>
  </link>
  <link name="iiwa_link_7">
    <visual><origin xyz="0 0 0.0225"/><geometry><cylinder length="0.045" radius="0.045"/></geometry></visual>
  </link>
  <link name="iiwa_link_ee"/>

  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/><child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="320" velocity="1.48353"/>
  </joint>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/><child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="320" velocity="1.48353"/>
  </joint>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/><child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="176" velocity="1.74533"/>
  </joint>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/><child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="176" velocity="1.30900"/>
  </joint>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/><child link="iiwa_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="110" velocity="2.26893"/>
  </joint>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/><child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="40" velocity="2.35619"/>
  </joint>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/><child link="iiwa_link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.05433" upper="3.05433" effort="40" velocity="2.35619"/>
  </joint>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/><child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
</robot>
