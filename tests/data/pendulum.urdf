<?xml version="1.0"?>
<!-- One link about y hanging along -z: the electric-armar6 forearm (4 kg, centre of mass
     0.2 m from the axis, 0.04 kg m^2 about it), so the limb plant can be checked against
     the single joint. -->
<robot name="pendulum">
  <link name="base">
    <inertial><mass value="1.0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="elbow" type="continuous">
    <parent link="base"/><child link="fore"/><axis xyz="0 1 0"/>
  </joint>
  <link name="fore">
    <inertial><origin xyz="0 0 -0.2"/><mass value="4.0"/>
      <inertia ixx="0.04" iyy="0.04" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
</robot>
