<?xml version="1.0"?>
<!--
  The 2-DOF planar arm of the paper's Section V (see README.md beside this file for the source of
  every number). Both joints turn about z; at q = 0 both links hang along -y. Gravity acts along -y
  and is stored in robot.toml, since a URDF cannot hold it.
-->
<robot name="paper_2dof">
  <link name="base">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.06 0.06"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
    </visual>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="100" velocity="10"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0 -0.091 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.05"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.225 0" rpy="1.5707963268 0 0"/>
      <geometry><cylinder radius="0.02" length="0.45"/></geometry>
      <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
    </visual>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 -0.45 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="100" velocity="10"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0 -0.048 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.05"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.225 0" rpy="1.5707963268 0 0"/>
      <geometry><cylinder radius="0.02" length="0.45"/></geometry>
      <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>
    </visual>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0 -0.45 0" rpy="0 0 0"/>
  </joint>

  <link name="tip"/>
</robot>
