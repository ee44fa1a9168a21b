<?xml version="1.0"?>
<!-- Parallel-jaw gripper modelled on the Robotiq 2F-85: 85 mm stroke, 0.925 kg, pads ~22 mm wide.
     The real linkage is replaced by two prismatic fingers; right_finger_joint mimics
     finger_joint (the simulator couples them in code, as rapier has no mimic joints).
     finger_joint = travel of each pad towards the centre: 0 = open (85 mm), 0.0425 = closed.
     The frame gripper_base_link is bolted to the arm's tool0 (see robots/ur3e.toml). -->
<robot name="robotiq_2f85">
  <material name="gripper_black"><color rgba="0.12 0.12 0.13 1"/></material>
  <material name="pad_grey"><color rgba="0.45 0.45 0.47 1"/></material>
  <link name="gripper_base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.85"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.015"/></geometry>
      <material name="gripper_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.015"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.06 0.1 0.09"/></geometry>
      <material name="gripper_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.06 0.1 0.09"/></geometry>
    </collision>
  </link>
  <link name="left_finger">
    <inertial>
      <origin xyz="0 0.006 0.13" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1.2e-5" ixy="0" ixz="0" iyy="1.2e-5" iyz="0" izz="3e-6"/>
    </inertial>
    <!-- the pad: its inner face is the plane y = 0 of this link -->
    <visual>
      <origin xyz="0 0.005 0.145" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.04"/></geometry>
      <material name="pad_grey"/>
    </visual>
    <!-- two stacked halves: separate contact manifolds give the pad torsional grip -->
    <collision name="pad_upper">
      <origin xyz="0 0.005 0.135" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.02"/></geometry>
    </collision>
    <collision name="pad_lower">
      <origin xyz="0 0.005 0.155" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.02"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.015 0.11" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.05"/></geometry>
      <material name="gripper_black"/>
    </visual>
  </link>
  <link name="right_finger">
    <inertial>
      <origin xyz="0 -0.006 0.13" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1.2e-5" ixy="0" ixz="0" iyy="1.2e-5" iyz="0" izz="3e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.005 0.145" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.04"/></geometry>
      <material name="pad_grey"/>
    </visual>
    <!-- two stacked halves: separate contact manifolds give the pad torsional grip -->
    <collision name="pad_upper">
      <origin xyz="0 -0.005 0.135" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.02"/></geometry>
    </collision>
    <collision name="pad_lower">
      <origin xyz="0 -0.005 0.155" rpy="0 0 0"/>
      <geometry><box size="0.022 0.01 0.02"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.015 0.11" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.05"/></geometry>
      <material name="gripper_black"/>
    </visual>
  </link>
  <joint name="finger_joint" type="prismatic">
    <parent link="gripper_base_link"/>
    <child link="left_finger"/>
    <origin xyz="0 0.0425 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.15"/>
  </joint>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="gripper_base_link"/>
    <child link="right_finger"/>
    <origin xyz="0 -0.0425 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.15"/>
    <mimic joint="finger_joint" multiplier="1" offset="0"/>
  </joint>
</robot>
