<?xml version="1.0"?>
<!-- A 3-DOF spatial arm for the serial-model tests: offsets off every axis,
     full inertia tensors with rotated inertial frames, a fixed mount and a
     fixed tool link (merged into link3). Written for mrmjax, no upstream. -->
<robot name="arm3">
  <link name="world_base"/>
  <link name="base_link">
    <inertial><origin xyz="0 0 0.05"/><mass value="3.0"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="mount" type="fixed">
    <parent link="world_base"/><child link="base_link"/>
    <origin xyz="0.1 -0.05 0.02" rpy="0 0 0.3"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.013 -0.021 0.11" rpy="0.1 -0.2 0.3"/>
      <mass value="2.1"/>
      <inertia ixx="0.031" ixy="0.0012" ixz="-0.0021" iyy="0.027" iyz="0.0017" izz="0.019"/>
    </inertial>
  </link>
  <joint name="shoulder_yaw" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0.02 0.01 0.3" rpy="0 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.19 0.017 -0.012" rpy="-0.25 0.15 0.05"/>
      <mass value="1.7"/>
      <inertia ixx="0.006" ixy="-0.0007" ixz="0.0009" iyy="0.041" iyz="-0.0011" izz="0.043"/>
    </inertial>
  </link>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.05 0.02 0.12" rpy="0.4 0.1 -0.1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.16 -0.011 0.023" rpy="0.3 0.2 -0.4"/>
      <mass value="0.9"/>
      <inertia ixx="0.0031" ixy="0.0004" ixz="-0.0003" iyy="0.019" iyz="0.0006" izz="0.0205"/>
    </inertial>
  </link>
  <joint name="elbow" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.41 0.03 -0.02" rpy="0 -0.2 0"/>
    <axis xyz="0.1 0.6 0.8"/>
  </joint>
  <link name="tool_link">
    <inertial>
      <origin xyz="0.02 0.01 0.0"/>
      <mass value="0.35"/>
      <inertia ixx="0.0004" ixy="0.00002" ixz="0.00001" iyy="0.0005" iyz="-0.00003" izz="0.0006"/>
    </inertial>
  </link>
  <joint name="tool_mount" type="fixed">
    <parent link="link3"/><child link="tool_link"/>
    <origin xyz="0.33 0.015 0.01" rpy="0.2 0 0.1"/>
  </joint>
</robot>
