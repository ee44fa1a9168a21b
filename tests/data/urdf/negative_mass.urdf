<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link">
    <inertial>
      <mass value="-2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
</robot>
