<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link">
  <joint name="j1" type="revolute">
</robot>
