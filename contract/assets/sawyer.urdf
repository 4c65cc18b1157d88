<?xml version="1.0"?>
<!-- Rethink Sawyer arm for cotrans: kinematics from the sawyer_description joint table
     (sawyer_robot d1ef3d0, sawyer_base.urdf.xacro); inertias and collision cylinders are
     plausible estimates written for this project, not vendor data. Used by the controller
     kinematics (Pinocchio) and the emulator physics (PyBullet). Units: m, kg, rad, rad/s, N*m. -->
<robot name="sawyer">
  <link name="base">
  </link>
  <link name="right_arm_base_link">
    <inertial><origin xyz="0 0 0.04" rpy="0 0 0"/><mass value="2.07"/><inertia ixx="0.00504" ixy="0" ixz="0" iyy="0.00504" iyz="0" izz="0.00662"/></inertial>
    <collision><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.1"/></geometry></collision>
    <visual><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.1"/></geometry></visual>
  </link>
  <link name="right_l0">
    <inertial><origin xyz="0.03 0.01 0.13" rpy="0 0 0"/><mass value="5.32"/><inertia ixx="0.03405" ixy="0" ixz="0" iyy="0.03405" iyz="0" izz="0.01702"/></inertial>
    <collision><origin xyz="0.02 0 0.12" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.24"/></geometry></collision>
    <visual><origin xyz="0.02 0 0.12" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.24"/></geometry></visual>
  </link>
  <link name="right_l1">
    <inertial><origin xyz="0 -0.06 0.07" rpy="0 0 0"/><mass value="4.51"/><inertia ixx="0.02372" ixy="0" ixz="0" iyy="0.02372" iyz="0" izz="0.01105"/></inertial>
    <collision><origin xyz="0 -0.05 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.22"/></geometry></collision>
    <visual><origin xyz="0 -0.05 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.22"/></geometry></visual>
  </link>
  <link name="right_l2">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.75"/><inertia ixx="0.01143" ixy="0" ixz="0" iyy="0.01143" iyz="0" izz="0.00315"/></inertial>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.26"/></geometry></collision>
    <visual><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.26"/></geometry></visual>
  </link>
  <link name="right_l3">
    <inertial><origin xyz="0 -0.05 -0.04" rpy="0 0 0"/><mass value="2.51"/><inertia ixx="0.01063" ixy="0" ixz="0" iyy="0.01063" iyz="0" izz="0.00452"/></inertial>
    <collision><origin xyz="0 -0.03 -0.03" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2"/></geometry></collision>
    <visual><origin xyz="0 -0.03 -0.03" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.2"/></geometry></visual>
  </link>
  <link name="right_l4">
    <inertial><origin xyz="0 0 0.14" rpy="0 0 0"/><mass value="1.11"/><inertia ixx="0.00744" ixy="0" ixz="0" iyy="0.00744" iyz="0" izz="0.00139"/></inertial>
    <collision><origin xyz="0 0 0.13" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.27"/></geometry></collision>
    <visual><origin xyz="0 0 0.13" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.27"/></geometry></visual>
  </link>
  <link name="right_l5">
    <inertial><origin xyz="0 -0.04 0.06" rpy="0 0 0"/><mass value="1.56"/><inertia ixx="0.00352" ixy="0" ixz="0" iyy="0.00352" iyz="0" izz="0.00195"/></inertial>
    <collision><origin xyz="0 -0.03 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.14"/></geometry></collision>
    <visual><origin xyz="0 -0.03 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.14"/></geometry></visual>
  </link>
  <link name="right_l6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.33"/><inertia ixx="0.00021" ixy="0" ixz="0" iyy="0.00021" iyz="0" izz="0.00033"/></inertial>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.04"/></geometry></collision>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.04"/></geometry></visual>
  </link>
  <link name="right_hand">
  </link>
  <joint name="right_arm_mount" type="fixed"><parent link="base"/><child link="right_arm_base_link"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <joint name="right_j0" type="revolute"><parent link="right_arm_base_link"/><child link="right_l0"/><origin xyz="0 0 0.08" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3.0503" upper="3.0503" velocity="1.74" effort="80.0"/></joint>
  <joint name="right_j1" type="revolute"><parent link="right_l0"/><child link="right_l1"/><origin xyz="0.081 0.05 0.237" rpy="-1.5708 1.5708 0"/><axis xyz="0 0 1"/><limit lower="-3.8095" upper="2.2736" velocity="1.328" effort="80.0"/></joint>
  <joint name="right_j2" type="revolute"><parent link="right_l1"/><child link="right_l2"/><origin xyz="0 -0.14 0.1425" rpy="1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-3.0426" upper="3.0426" velocity="1.957" effort="40.0"/></joint>
  <joint name="right_j3" type="revolute"><parent link="right_l2"/><child link="right_l3"/><origin xyz="0 -0.042 0.26" rpy="-1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-3.0439" upper="3.0439" velocity="1.957" effort="40.0"/></joint>
  <joint name="right_j4" type="revolute"><parent link="right_l3"/><child link="right_l4"/><origin xyz="0 -0.125 -0.1265" rpy="1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9761" upper="2.9761" velocity="3.485" effort="9.0"/></joint>
  <joint name="right_j5" type="revolute"><parent link="right_l4"/><child link="right_l5"/><origin xyz="0 0.031 0.275" rpy="-1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9761" upper="2.9761" velocity="3.485" effort="9.0"/></joint>
  <joint name="right_j6" type="revolute"><parent link="right_l5"/><child link="right_l6"/><origin xyz="0 -0.11 0.1053" rpy="-1.5708 -0.17453 3.1416"/><axis xyz="0 0 1"/><limit lower="-4.7124" upper="4.7124" velocity="4.545" effort="9.0"/></joint>
  <joint name="right_hand" type="fixed"><parent link="right_l6"/><child link="right_hand"/><origin xyz="0 0 0.0245" rpy="0 0 1.570796"/></joint>
</robot>
