<?xml version="1.0"?>
<!-- A 2-link planar test arm: shoulder and elbow pitch about y, links hanging along -z at
     q = 0. Masses, lengths and inertias are round test numbers, not a real robot. -->
<robot name="two_link">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="80" velocity="3"/>
  </joint>
  <link name="upper">
    <inertial><origin xyz="0 0 -0.15"/><mass value="2.0"/>
      <inertia ixx="0.016" iyy="0.016" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="fore"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="2.6" effort="60" velocity="3"/>
  </joint>
  <link name="fore">
    <inertial><origin xyz="0.01 0 -0.12"/><mass value="1.5"/>
      <inertia ixx="0.009" iyy="0.01" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
</robot>
