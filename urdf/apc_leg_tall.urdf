<?xml version="1.0"?>
<!--
  apc_leg_tall: the paper's one-legged robot (urdf/apc_leg.urdf) with a heavier and taller
  trunk, the second robot of the generality tests (issue 8).

  What differs from apc_leg.urdf:
  - trunk: a 1.0 kg point mass (paper: 0.5036 kg) 0.10 m above the waist frame (paper: 0.06 m,
    the top of the waist box). Total mass 3.5 kg (paper: 3.0036 kg); the trunk sits 0.38 m
    above the sole in the straight pose (paper: 0.34 m).
  - names, so that nothing can rely on the paper's: the foot (root) link is `sole_plate`, the
    joints are ankle_x, ankle_y, knee_y, hip_y, hip_x (axes in the name), the leg links
    ankle_cross, lower_leg, upper_leg, hip_cross. The push points keep the paper's names:
    `waist` (point B) and `trunk` (point A).
  Everything else (foot, link lengths, masses and inertias of foot/shank/thigh/waist, joint
  limits, 2 N*m effort limits) is the same.

  Configuration it needs (sim and controller):
    urdf_path: urdf/apc_leg_tall.urdf, foot_link: sole_plate, ankle_sensor_joint: ankle_x,
    joints / joint_names: any order of the five, e.g. [hip_x, hip_y, knee_y, ankle_y, ankle_x],
    squat: squat_joints [ankle_y, knee_y, hip_y], squat_ratios [1.0, -2.0, 1.0] (trunk upright),
    initial pose: ankle_y = hip_y = 0.2, knee_y = -0.4, the rolls 0 (the squat's first pose).

  Frames: the `sole_plate` frame is the `sole` frame: on the ground directly under the ankle,
  x forward, z up (REP-103). Units: m, kg, kg*m^2, rad, N*m.
-->
<robot name="apc_leg_tall">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>

  <!-- Sole: x in [-0.05, 0.10] m, y in [-0.05, 0.05] m (the paper's stability area), 0.04 m high. -->
  <link name="sole_plate">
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

  <joint name="ankle_x" type="revolute">
    <parent link="sole_plate"/>
    <child link="ankle_cross"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="2.0" velocity="10.0"/>
  </joint>

  <link name="ankle_cross">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>

  <joint name="ankle_y" type="revolute">
    <parent link="ankle_cross"/>
    <child link="lower_leg"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.8" upper="1.0" effort="2.0" velocity="10.0"/>
  </joint>

  <!-- Lower leg (the shank): 0.12 m, 0.822 kg (0.821 here + 1 g in ankle_cross), r = 0.02 m. -->
  <link name="lower_leg">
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

  <!-- Knee flexion is negative (upper leg leans back); no bending backwards past straight. -->
  <joint name="knee_y" type="revolute">
    <parent link="lower_leg"/>
    <child link="upper_leg"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.3" upper="0.0" effort="2.0" velocity="10.0"/>
  </joint>

  <!-- Upper leg (the thigh): 0.12 m, 0.587 kg (0.586 here + 1 g in hip_cross), r = 0.02 m. -->
  <link name="upper_leg">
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

  <!-- hip_y: positive leans the trunk forward; the limit keeps it out of the lower leg. -->
  <joint name="hip_y" type="revolute">
    <parent link="upper_leg"/>
    <child link="hip_cross"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="1.6" effort="2.0" velocity="10.0"/>
  </joint>

  <link name="hip_cross">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>

  <joint name="hip_x" type="revolute">
    <parent link="hip_cross"/>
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
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
  </joint>

  <!-- Trunk: a 1.0 kg point mass 0.10 m above the waist frame (paper: 0.5036 kg at 0.06 m).
       Push point A is here. -->
  <link name="trunk">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.02"/>
      <geometry><cylinder radius="0.006" length="0.04"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.025"/></geometry>
    </collision>
  </link>
</robot>
