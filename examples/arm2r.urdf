<?xml version="1.0"?>
<!-- A planar two-link arm (both joints about z) for examples/urdf_robot.py:
     links of 1.0 m and 1.2 m like the paper's, with 3-D inertia tensors and
     centres of mass slightly off the link lines. -->
<robot name="arm2r">
  <link name="base"/>
  <link name="upper">
    <inertial>
      <origin xyz="0.5 0.02 0.0"/>
      <mass value="1.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.085" iyz="0" izz="0.086"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="10"/>
  </joint>
  <link name="fore">
    <inertial>
      <origin xyz="0.6 -0.03 0.0"/>
      <mass value="1.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.12" iyz="0" izz="0.121"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="fore"/>
    <origin xyz="1.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="10"/>
  </joint>
  <link name="hand"/>
  <joint name="wrist" type="fixed">
    <parent link="fore"/><child link="hand"/>
    <origin xyz="1.2 0 0"/>
  </joint>
</robot>
