<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link"/>
  <link name="shoulder_link"/>
  <joint name="slider" type="planar">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
  </joint>
</robot>
