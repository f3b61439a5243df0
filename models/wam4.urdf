<?xml version="1.0"?>
<!--
  4-DOF Barrett WAM (joints J1 base yaw, J2 shoulder pitch, J3 upper-arm twist, J4 elbow) with an
  eye-in-hand camera at the end of the forearm. Written for uvsopt from Barrett Technology,
  "WAM Arm User's Manual", document D1001 version AH.00 (2008): Table 4 (4-DOF frame parameters,
  standard DH in the convention of Spong, Hutchinson and Vidyasagar), the tool frame row of
  Table 4 (d = 0.35 m along z4) and Table 6 (joint limits). Sources and conventions:
  models/README.md.

  Standard DH (m, rad):   i   a        alpha    d      theta
                          1   0        -pi/2    0      q1
                          2   0         pi/2    0      q2
                          3   0.045    -pi/2    0.55   q3
                          4  -0.045     pi/2    0      q4
                          T   0         0       0.35   0

  Frame of wam_link<i> = DH frame i-1 turned by q_i about its z (origin on the axis of joint i);
  DH frame i = wam_link<i> * Tz(d_i) Tx(a_i) Rx(alpha_i). wam_link0 = DH frame 0 (shoulder).
  wam_tool = DH frame 4 * Tz(0.35); camera_link = wam_tool * Rz(-pi/2): optical axis +z along
  the forearm, x right and y down in the image, upright (x horizontal) at the default pose. Masses and centres of mass approximate Barrett's published
  mass properties; inertias, velocity and effort limits are plausible values for simulation.
-->
<robot name="wam4">
  <material name="wam_white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="wam_grey"><color rgba="0.42 0.43 0.47 1"/></material>
  <material name="camera_black"><color rgba="0.08 0.08 0.08 1"/></material>
  <link name="wam_link0">
    <visual>
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry><box size="0.28 0.28 0.25"/></geometry>
      <material name="wam_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.22" rpy="0 0 0"/>
      <geometry><box size="0.28 0.28 0.25"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <mass value="20"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.3"/>
    </inertial>
  </link>
  <joint name="wam_j1" type="revolute">
    <parent link="wam_link0"/>
    <child link="wam_link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" velocity="2" effort="60"/>
  </joint>
  <link name="wam_link1">
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.1"/></geometry>
      <material name="wam_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.1"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.0044 -0.0007 -0.1219" rpy="-1.5707963267948966 0 0"/>
      <mass value="10.7677"/>
      <inertia ixx="0.135" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.114"/>
    </inertial>
  </link>
  <joint name="wam_j2" type="revolute">
    <parent link="wam_link1"/>
    <child link="wam_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" velocity="2" effort="60"/>
  </joint>
  <link name="wam_link2">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2"/></geometry>
      <material name="wam_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.0024 -0.0154 0.0311" rpy="1.5707963267948966 0 0"/>
      <mass value="3.8749"/>
      <inertia ixx="0.0214" ixy="0" ixz="0" iyy="0.0172" iyz="0" izz="0.0194"/>
    </inertial>
  </link>
  <joint name="wam_j3" type="revolute">
    <parent link="wam_link2"/>
    <child link="wam_link3"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" velocity="3" effort="30"/>
  </joint>
  <link name="wam_link3">
    <visual>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.1"/></geometry>
      <material name="wam_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.275" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.55"/></geometry>
      <material name="wam_white"/>
    </visual>
    <visual>
      <origin xyz="0.0225 0 0.55" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
      <material name="wam_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.1"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.275" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.55"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.0225 0 0.55" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0067 0 0.3425" rpy="-1.5707963267948966 0 0"/>
      <mass value="1.8023"/>
      <inertia ixx="0.0599" ixy="0" ixz="0" iyy="0.0032" iyz="0" izz="0.0596"/>
    </inertial>
  </link>
  <joint name="wam_j4" type="revolute">
    <parent link="wam_link3"/>
    <child link="wam_link4"/>
    <origin xyz="0.045 0 0.55" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.9" upper="3.1" velocity="3" effort="30"/>
  </joint>
  <link name="wam_link4">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="wam_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.0225 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.045"/></geometry>
      <material name="wam_white"/>
    </visual>
    <visual>
      <origin xyz="-0.045 -0.175 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.35"/></geometry>
      <material name="wam_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0225 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.045"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.045 -0.175 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.35"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.034 -0.1405 0" rpy="1.5707963267948966 0 0"/>
      <mass value="1.0651"/>
      <inertia ixx="0.0186" ixy="0" ixz="0" iyy="0.019" iyz="0" izz="0.0019"/>
    </inertial>
  </link>
  <joint name="wam_tool_joint" type="fixed">
    <parent link="wam_link4"/>
    <child link="wam_tool"/>
    <origin xyz="-0.045 -0.35 0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="wam_tool"/>
  <joint name="wam_camera_joint" type="fixed">
    <parent link="wam_tool"/>
    <child link="camera_link"/>
    <origin xyz="0 0 0" rpy="0 0 -1.5707963267948966"/>
  </joint>
  <link name="camera_link">
    <visual>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.04 0.05"/></geometry>
      <material name="camera_black"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.005" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.01"/></geometry>
      <material name="camera_black"/>
    </visual>
    <inertial>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.00005" ixy="0" ixz="0" iyy="0.00005" iyz="0" izz="0.00005"/>
    </inertial>
  </link>
</robot>
