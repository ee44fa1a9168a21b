<?xml version="1.0"?>
<!-- UR3e (e-Series) from Universal Robots' published DH parameters:
     d1=0.15185 a2=-0.24355 a3=-0.2132 d4=0.13105 d5=0.08535 d6=0.0921, alpha=[pi/2,0,0,pi/2,-pi/2,0].
     Each joint origin is the DH step written in URDF form (Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i)),
     so FK from base_link to tool0 equals standard DH and matches the controller: base_link is the
     controller's "base" frame (RTDE actual_TCP_pose is expressed in it) and tool0 is the flange.
     Joint zeros and signs are the real robot's (RTDE actual_q). Geometry is primitive. -->
<robot name="ur3e">
  <material name="ur_grey"><color rgba="0.75 0.76 0.78 1"/></material>
  <material name="ur_blue"><color rgba="0.36 0.56 0.75 1"/></material>
  <material name="ur_dark"><color rgba="0.2 0.2 0.22 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00443" ixy="0" ixz="0" iyy="0.00443" iyz="0" izz="0.0072"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.09"/></geometry>
      <material name="ur_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.09"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.98"/>
      <inertia ixx="0.008093" ixy="0" ixz="0" iyy="0.008093" iyz="0" izz="0.005625"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.02 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.058" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 -0.02 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.058" length="0.12"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.121775 0 0.12" rpy="0 0 0"/>
      <mass value="3.4445"/>
      <inertia ixx="0.0217" ixy="0" ixz="0" iyy="0.0217" iyz="0" izz="0.00961"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.13"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.13"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.121775 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.045" length="0.15355"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.121775 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.045" length="0.15355"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.24355 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="-0.24355 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.1066 0 0.03" rpy="0 0 0"/>
      <mass value="1.437"/>
      <inertia ixx="0.00654" ixy="0" ixz="0" iyy="0.00654" iyz="0" izz="0.00354"/>
    </inertial>
    <visual>
      <origin xyz="-0.1066 0 0.03" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.038" length="0.1432"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.1066 0 0.03" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.038" length="0.1432"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.2132 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.11"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="-0.2132 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.11"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.871"/>
      <inertia ixx="0.002085" ixy="0" ixz="0" iyy="0.002085" iyz="0" izz="0.00225"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 -0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.805"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.00183"/>
    </inertial>
    <visual>
      <origin xyz="0 0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <mass value="0.261"/>
      <inertia ixx="0.000136" ixy="0" ixz="0" iyy="0.000136" iyz="0" izz="0.000179"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.025"/></geometry>
      <material name="ur_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.025"/></geometry>
    </collision>
  </link>
  <link name="tool0">
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.15185" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="54" velocity="3.141592653589793"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="54" velocity="3.141592653589793"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.24355 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="28" velocity="3.141592653589793"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.2132 0 0.13105" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="9" velocity="6.283185307179586"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.08535 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="9" velocity="6.283185307179586"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.0921 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="9" velocity="6.283185307179586"/>
  </joint>
  <joint name="wrist_3_flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
