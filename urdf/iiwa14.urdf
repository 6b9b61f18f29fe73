<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820, written for baornn_torch from the arm's published kinematic facts:
  joint axes z, y, z, -y, z, y, z; base->A2 0.36 m, A2->A4 0.42 m, A4->A6 0.40 m, A6->flange 0.126 m
  (flange at z = 1.306 m with all joints at zero); position limits +-170, +-120, +-170, +-120, +-170,
  +-120, +-175 deg; velocity limits 85, 85, 100, 75, 130, 135, 135 deg/s.
  Links are plain cylinders.
  Inertial parameters (mass [kg], centre of mass [m], inertia about it [kg m^2]) are the published ones of
  the public iiwa 14 descriptions (Drake's iiwa14 model and MuJoCo Menagerie's kuka_iiwa_14/iiwa14.xml,
  which agree): link masses 5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2 kg. Those descriptions give them in link
  frames turned against these (whose axes are the base's at q = 0); here the centres of mass and the
  principal inertias are rotated into this file's frames (e.g. link 2: COM (0.0003, 0.059, 0.042) and
  diagonal (0.0305, 0.0304, 0.011) there are (-0.0003, 0.042, 0.059) and (0.0305, 0.011, 0.0304) here).
  The physics plant (plant=mujoco) uses them; the kinematics do not.
  The surgical tool is NOT part of this file: baornn_torch adds it from config.
-->
<robot name="iiwa14">
  <link name="iiwa_link_0">
    <inertial><origin xyz="-0.1 0 0.07"/><mass value="5.0"/><inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/></inertial>
    <visual><origin xyz="0 0 0.07875"/><geometry><cylinder length="0.1575" radius="0.09"/></geometry></visual>
  </link>
  <link name="iiwa_link_1">
    <inertial><origin xyz="0 -0.03 0.12"/><mass value="5.76"/><inertia ixx="0.0333" ixy="0" ixz="0" iyy="0.033" iyz="0" izz="0.0123"/></inertial>
    <visual><origin xyz="0 0 0.10125"/><geometry><cylinder length="0.2025" radius="0.07"/></geometry></visual>
  </link>
  <link name="iiwa_link_2">
    <inertial><origin xyz="-0.0003 0.042 0.059"/><mass value="6.35"/><inertia ixx="0.0305" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.0304"/></inertial>
    <visual><origin xyz="0 0 0.10225"/><geometry><cylinder length="0.2045" radius="0.07"/></geometry></visual>
  </link>
  <link name="iiwa_link_3">
    <inertial><origin xyz="0 0.03 0.13"/><mass value="3.5"/><inertia ixx="0.025" ixy="0" ixz="0" iyy="0.0238" iyz="0" izz="0.0076"/></inertial>
    <visual><origin xyz="0 0 0.10775"/><geometry><cylinder length="0.2155" radius="0.065"/></geometry></visual>
  </link>
  <link name="iiwa_link_4">
    <inertial><origin xyz="0 -0.034 0.067"/><mass value="3.5"/><inertia ixx="0.017" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.0164"/></inertial>
    <visual><origin xyz="0 0 0.09225"/><geometry><cylinder length="0.1845" radius="0.065"/></geometry></visual>
  </link>
  <link name="iiwa_link_5">
    <inertial><origin xyz="-0.0001 -0.021 0.076"/><mass value="3.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.0087" iyz="0" izz="0.00449"/></inertial>
    <visual><origin xyz="0 0 0.10775"/><geometry><cylinder length="0.2155" radius="0.06"/></geometry></visual>
  </link>
  <link name="iiwa_link_6">
    <inertial><origin xyz="0 0.0004 0.0006"/><mass value="1.8"/><inertia ixx="0.0049" ixy="0" ixz="0" iyy="0.0036" iyz="0" izz="0.0047"/></inertial>
    <visual><origin xyz="0 0 0.0405"/><geometry><cylinder length="0.081" radius="0.055"/></geometry></visual>
  </link>
  <link name="iiwa_link_7">
    <inertial><origin xyz="0 0 0.02"/><mass value="1.2"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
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
