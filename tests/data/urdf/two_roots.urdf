<?xml version="1.0"?>
<robot name="broken">
  <link name="base_link"/>
  <link name="floating_link"/>
</robot>
