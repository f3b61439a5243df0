<?xml version="1.0"?>
<!--
  6-DOF Unimation PUMA 560 with an eye-in-hand camera at the end effector. Written for uvsopt
  from the standard DH model of P. Corke's Robotics Toolbox (mdl_puma560.m / Puma560.py, after
  Corke and Armstrong-Helouvry, "A search for consensus among model parameters reported for the
  PUMA 560 robot", ICRA 1994); joint limits (qlim) as in that model, after Wang and Chen, IEEE
  Trans. Robotics and Automation 7(4), 1991. Sources and conventions: models/README.md.

  Standard DH (m, rad):   i   a        alpha    d        theta
                          1   0         pi/2    0        q1
                          2   0.4318    0       0        q2
                          3   0.0203   -pi/2    0.15005  q3
                          4   0         pi/2    0.4318   q4
                          5   0        -pi/2    0        q5
                          6   0         0       0        q6

  d1 = 0 as in Corke's MATLAB model: puma_link0 (the world frame) is DH frame 0, at shoulder
  height; the pedestal (0.672 m, Corke's Python model) is drawn below it as visual geometry only.
  Frame of puma_link<i> = DH frame i-1 turned by q_i about its z; DH frame i = puma_link<i> *
  Tz(d_i) Tx(a_i) Rx(alpha_i). puma_tool = DH frame 6 (flange, no tool transform, as Corke);
  camera_link = puma_tool * Rz(-pi/2): optical axis +z along the approach axis z6, x right and
  y down in the image, upright at Corke's nominal pose qn.
  Masses, centres of mass and inertias follow Corke's model (m1, zero there, is set to 10 kg;
  two inertia diagonals are raised slightly to be physically valid); velocity and effort limits
  are plausible values for simulation.
-->
<robot name="puma560">
  <material name="puma_beige"><color rgba="0.86 0.8 0.66 1"/></material>
  <material name="puma_grey"><color rgba="0.3 0.3 0.33 1"/></material>
  <material name="camera_black"><color rgba="0.08 0.08 0.08 1"/></material>
  <link name="puma_link0">
    <visual>
      <origin xyz="0 0 -0.46" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.42"/></geometry>
      <material name="puma_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.657" rpy="0 0 0"/>
      <geometry><box size="0.4 0.4 0.03"/></geometry>
      <material name="puma_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.46" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.42"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.657" rpy="0 0 0"/>
      <geometry><box size="0.4 0.4 0.03"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <mass value="20"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.3"/>
    </inertial>
  </link>
  <joint name="puma_j1" type="revolute">
    <parent link="puma_link0"/>
    <child link="puma_link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.7925268032" upper="2.7925268032" velocity="3" effort="97.6"/>
  </joint>
  <link name="puma_link1">
    <visual>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.25"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.25"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <mass value="10"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0.2"/>
    </inertial>
  </link>
  <joint name="puma_j2" type="revolute">
    <parent link="puma_link1"/>
    <child link="puma_link2"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.7853981634" upper="3.926990817" velocity="3" effort="186.4"/>
  </joint>
  <link name="puma_link2">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.24"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <visual>
      <origin xyz="0.2159 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.07" length="0.4318"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.24"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.2159 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.07" length="0.4318"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.068 0.006 0.2275" rpy="0 0 0"/>
      <mass value="17.4"/>
      <inertia ixx="0.13" ixy="0" ixz="0" iyy="0.524" iyz="0" izz="0.539"/>
    </inertial>
  </link>
  <joint name="puma_j3" type="revolute">
    <parent link="puma_link2"/>
    <child link="puma_link3"/>
    <origin xyz="0.4318 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.926990817" upper="0.7853981634" velocity="3" effort="89.4"/>
  </joint>
  <link name="puma_link3">
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.12"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.075025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.15005"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <visual>
      <origin xyz="0.01015 0 0.15005" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.0203"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.075025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.15005"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.01015 0 0.15005" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.0203"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.07 0.16415" rpy="-1.5707963267948966 0 0"/>
      <mass value="4.8"/>
      <inertia ixx="0.066" ixy="0" ixz="0" iyy="0.086" iyz="0" izz="0.025"/>
    </inertial>
  </link>
  <joint name="puma_j4" type="revolute">
    <parent link="puma_link3"/>
    <child link="puma_link4"/>
    <origin xyz="0.0203 0 0.15005" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.9198621772" upper="2.9670597284" velocity="5" effort="24.2"/>
  </joint>
  <link name="puma_link4">
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry>
      <material name="puma_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2159" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.4318"/></geometry>
      <material name="puma_beige"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.2159" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.4318"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.4508" rpy="1.5707963267948966 0 0"/>
      <mass value="0.82"/>
      <inertia ixx="0.0018" ixy="0" ixz="0" iyy="0.0013" iyz="0" izz="0.0018"/>
    </inertial>
  </link>
  <joint name="puma_j5" type="revolute">
    <parent link="puma_link4"/>
    <child link="puma_link5"/>
    <origin xyz="0 0 0.4318" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.745329252" upper="1.745329252" velocity="5" effort="20.1"/>
  </joint>
  <link name="puma_link5">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
      <material name="puma_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
      <mass value="0.34"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="puma_j6" type="revolute">
    <parent link="puma_link5"/>
    <child link="puma_link6"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.6425758103" upper="4.6425758103" velocity="5" effort="21.3"/>
  </joint>
  <link name="puma_link6">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.04"/></geometry>
      <material name="puma_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.04"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.032" rpy="0 0 0"/>
      <mass value="0.09"/>
      <inertia ixx="0.00015" ixy="0" ixz="0" iyy="0.00015" iyz="0" izz="0.00004"/>
    </inertial>
  </link>
  <joint name="puma_tool_joint" type="fixed">
    <parent link="puma_link6"/>
    <child link="puma_tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="puma_tool"/>
  <joint name="puma_camera_joint" type="fixed">
    <parent link="puma_tool"/>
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
