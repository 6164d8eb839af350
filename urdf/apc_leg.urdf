<?xml version="1.0"?>
<!--
  The one-legged robot of "Disturbance rejection control based on acceleration projection
  method for walking robots", Table 1, with the assumptions the paper leaves open
  (see README "The robot").

  Chain (from the ground up): foot -ankle_roll(x)- ankle_link -ankle_pitch(y)- shank
  -knee(y)- thigh -hip_pitch(y)- hip_link -hip_roll(x)- waist -fixed- trunk.

  Frames: the `foot` frame is the `sole` frame: on the ground directly under the ankle,
  x forward, z up (REP-103). Units: m, kg, kg*m^2, rad, N*m.

  Masses (Table 1): foot 0.656, shank 0.822, thigh 0.587, waist 0.435, trunk point mass 0.5036.
  The two cross links of the 2-DOF ankle and hip carry 1 g each, taken from the shank and the
  thigh, so the total stays 3.0036 kg.
-->
<robot name="apc_leg">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>

  <!-- Sole: x in [-0.05, 0.10] m, y in [-0.05, 0.05] m (the paper's stability area), 0.04 m high. -->
  <link name="foot">
    <inertial>
      <origin xyz="0.025 0 0.02" rpy="0 0 0"/>
      <mass value="0.656"/>
      <inertia ixx="6.3413e-4" ixy="0" ixz="0" iyy="1.31747e-3" iyz="0" izz="1.77667e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0 0.02"/>
      <geometry><box size="0.15 0.10 0.04"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0.025 0 0.02"/>
      <geometry><box size="0.15 0.10 0.04"/></geometry>
    </collision>
  </link>

  <joint name="ankle_roll" type="revolute">
    <parent link="foot"/>
    <child link="ankle_link"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="2.0" velocity="10.0"/>
  </joint>

  <link name="ankle_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>

  <joint name="ankle_pitch" type="revolute">
    <parent link="ankle_link"/>
    <child link="shank"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.8" upper="1.0" effort="2.0" velocity="10.0"/>
  </joint>

  <!-- Shank: 0.12 m, 0.822 kg (0.821 here + 1 g in ankle_link), cylinder r = 0.02 m. -->
  <link name="shank">
    <inertial>
      <origin xyz="0 0 0.06"/>
      <mass value="0.821"/>
      <inertia ixx="1.06730e-3" ixy="0" ixz="0" iyy="1.06730e-3" iyz="0" izz="1.642e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06"/>
      <geometry><cylinder radius="0.02" length="0.12"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06"/>
      <geometry><cylinder radius="0.02" length="0.10"/></geometry>
    </collision>
  </link>

  <!-- Knee flexion is negative (thigh leans back); it does not bend backwards past straight. -->
  <joint name="knee" type="revolute">
    <parent link="shank"/>
    <child link="thigh"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.3" upper="0.0" effort="2.0" velocity="10.0"/>
  </joint>

  <!-- Thigh: 0.12 m, 0.587 kg (0.586 here + 1 g in hip_link), cylinder r = 0.02 m. -->
  <link name="thigh">
    <inertial>
      <origin xyz="0 0 0.06"/>
      <mass value="0.586"/>
      <inertia ixx="7.6180e-4" ixy="0" ixz="0" iyy="7.6180e-4" iyz="0" izz="1.172e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06"/>
      <geometry><cylinder radius="0.02" length="0.12"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06"/>
      <geometry><cylinder radius="0.02" length="0.10"/></geometry>
    </collision>
  </link>

  <!-- Hip pitch: positive leans the trunk forward; the limit keeps the trunk out of the shank. -->
  <joint name="hip_pitch" type="revolute">
    <parent link="thigh"/>
    <child link="hip_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="1.6" effort="2.0" velocity="10.0"/>
  </joint>

  <link name="hip_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>

  <joint name="hip_roll" type="revolute">
    <parent link="hip_link"/>
    <child link="waist"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="2.0" velocity="10.0"/>
  </joint>

  <!-- Waist: 0.06 m, 0.435 kg, box 0.08 x 0.12 x 0.06 m. Push point B is on it. -->
  <link name="waist">
    <inertial>
      <origin xyz="0 0 0.03"/>
      <mass value="0.435"/>
      <inertia ixx="6.5250e-4" ixy="0" ixz="0" iyy="3.6250e-4" iyz="0" izz="7.5400e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03"/>
      <geometry><box size="0.08 0.12 0.06"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03"/>
      <geometry><box size="0.08 0.12 0.06"/></geometry>
    </collision>
  </link>

  <joint name="trunk_joint" type="fixed">
    <parent link="waist"/>
    <child link="trunk"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>

  <!-- Trunk: the paper's point mass (0.5036 kg) on top of the waist. Push point A is here. -->
  <link name="trunk">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.5036"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.025"/></geometry>
    </collision>
  </link>
</robot>
