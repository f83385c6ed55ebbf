<?xml version="1.0"?>
<!-- A planar 2R arm (both axes along z) with full 3-D inertia tensors and
     centres of mass off the link lines. Written for mrmjax, no upstream. -->
<robot name="planar2r">
  <link name="base"/>
  <link name="upper">
    <inertial>
      <origin xyz="0.47 0.031 0.012" rpy="0.05 -0.1 0.2"/>
      <mass value="1.3"/>
      <inertia ixx="0.0021" ixy="0.0003" ixz="-0.0002" iyy="0.112" iyz="0.0004" izz="0.113"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0.0 0.0 0.1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/>
  </joint>
  <link name="fore">
    <inertial>
      <origin xyz="0.55 -0.024 0.007" rpy="-0.1 0.05 0.1"/>
      <mass value="0.8"/>
      <inertia ixx="0.0011" ixy="-0.0002" ixz="0.0001" iyy="0.0835" iyz="-0.0003" izz="0.084"/>
    </inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="upper"/><child link="fore"/>
    <origin xyz="0.9 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/>
  </joint>
  <link name="hand"/>
  <joint name="wrist" type="fixed">
    <parent link="fore"/><child link="hand"/>
    <origin xyz="1.1 0.05 0.0"/>
  </joint>
</robot>
