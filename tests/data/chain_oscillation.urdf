<robot name="chain_oscillation">
<link name="base"/>
<link name="link1">
<inertial>
<origin xyz="0.1 0 0" rpy="0 0 0"/>
<mass value="1.2"/>
<inertia ixx="0.00012" iyy="0.004" izz="0.004" ixy="0" ixz="0" iyz="0"/>
</inertial>
</link>
<link name="link2">
<inertial>
<origin xyz="0.175 0 0" rpy="0 0 0"/>
<mass value="0.5"/>
<inertia ixx="5e-05" iyy="0.005104166666666666" izz="0.005104166666666666" ixy="0" ixz="0" iyz="0"/>
</inertial>
</link>
<joint name="j1" type="revolute">
<parent link="base"/>
<child link="link1"/>
<origin xyz="0 0 0" rpy="0 0 0"/>
<axis xyz="0 0 1"/>
<limit lower="-3" upper="3" effort="67.2" velocity="4.29"/>
</joint>
<joint name="j2" type="revolute">
<parent link="link1"/>
<child link="link2"/>
<origin xyz="0.2 0 0" rpy="0 0 0"/>
<axis xyz="0 0 1"/>
<limit lower="-3" upper="3" effort="67.2" velocity="4.29"/>
</joint>
</robot>
