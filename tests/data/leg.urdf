<?xml version="1.0"?>
<!-- A sagittal test leg (hip pitch, knee) hanging along -z, sized so that the hip sees about
     the paper's identified joint (I ~ 4.1 kg m^2, M g l ~ 65.7 N m with the knee straight).
     Round test numbers, not the Sarcos leg. -->
<robot name="test_leg">
  <link name="pelvis">
    <inertial><mass value="5.0"/><inertia ixx="0.05" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="hip" type="revolute">
    <parent link="pelvis"/><child link="thigh"/><axis xyz="0 1 0"/>
    <limit lower="-0.464" upper="1.8" effort="200" velocity="5"/>
  </joint>
  <link name="thigh">
    <inertial><origin xyz="0 0 -0.25"/><mass value="6.0"/>
      <inertia ixx="0.15" iyy="0.15" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="knee" type="revolute">
    <parent link="thigh"/><child link="shank"/><origin xyz="0 0 -0.5"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="0.05" effort="150" velocity="5"/>
  </joint>
  <link name="shank">
    <inertial><origin xyz="0 0 -0.15"/><mass value="8.0"/>
      <inertia ixx="0.2" iyy="0.2" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
</robot>
