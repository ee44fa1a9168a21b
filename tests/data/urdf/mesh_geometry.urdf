<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link">
    <collision>
      <geometry><mesh filename="package://ur_description/meshes/base.stl"/></geometry>
    </collision>
  </link>
</robot>
