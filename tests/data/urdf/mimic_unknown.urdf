<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link"/>
  <link name="finger"/>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="finger"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.1"/>
    <mimic joint="finger_joint"/>
  </joint>
</robot>
