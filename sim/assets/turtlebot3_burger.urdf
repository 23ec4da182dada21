<?xml version="1.0"?>
<!--
  TurtleBot3 Burger for pybullet, written from the public specification
  (turtlebot3_description burger URDF, ROBOTIS e-manual; see shared/reference/turtlebot3.md).
  Frames (REP-105): base_link is 0.010 m above base_footprint (the ground); x forward, y left.
  - base_link: box 0.140 x 0.140 x 0.143 m centred at (-0.032, 0, 0.070), 0.8257 kg.
  - wheels: continuous joints at (0, +/-0.080, 0.023), cylinder r 0.033 m, width 0.018 m,
    0.0285 kg each; both axes point +y, so a positive wheel speed drives forward. Their
    collision shape is a sphere of the wheel radius that touches only the ground (one smooth
    contact point; a cylinder on a plane chatters at a 25 ms physics step); the massless-ish
    fixed links wheel_*_guard carry the true wheel cylinders and touch only obstacles. The
    simulator sets these collision masks (sim/world.py). The wheel inertia includes the
    gearbox's reflected rotor inertia (XL430-W250, 258.5:1), 100x the bare wheel's; it also
    keeps pybullet's velocity motor from creeping at a 25 ms step.
  - caster: at (-0.081, 0, -0.004); modelled as a frictionless sphere (r 0.006 m) touching
    the ground, instead of the original box, so it slides like a ball caster.
  - base_scan: LiDAR at (-0.032, 0, 0.172) from base_link, 0.114 kg.
  Total mass about 1.0 kg. Products of inertia are dropped (principal axes = link axes).
-->
<robot name="turtlebot3_burger">
  <link name="base_link">
    <inertial>
      <origin xyz="-0.032 0 0.070" rpy="0 0 0"/>
      <mass value="0.8257"/>
      <inertia ixx="2.212e-3" ixy="0" ixz="0" iyy="2.119e-3" iyz="0" izz="2.006e-3"/>
    </inertial>
    <visual>
      <origin xyz="-0.032 0 0.070" rpy="0 0 0"/>
      <geometry><box size="0.140 0.140 0.143"/></geometry>
      <material name="dark"><color rgba="0.25 0.25 0.25 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.032 0 0.070" rpy="0 0 0"/>
      <geometry><box size="0.140 0.140 0.143"/></geometry>
    </collision>
  </link>

  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_left_link"/>
    <origin xyz="0.0 0.080 0.023" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="wheel_left_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0285"/>
      <inertia ixx="1.1e-3" ixy="0" ixz="0" iyy="1.1e-3" iyz="0" izz="2.0e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
      <material name="black"><color rgba="0.05 0.05 0.05 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
    </collision>
  </link>

  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_right_link"/>
    <origin xyz="0.0 -0.080 0.023" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="wheel_right_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0285"/>
      <inertia ixx="1.1e-3" ixy="0" ixz="0" iyy="1.1e-3" iyz="0" izz="2.0e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
      <material name="black"><color rgba="0.05 0.05 0.05 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
    </collision>
  </link>

  <joint name="caster_back_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_back_link"/>
    <origin xyz="-0.081 0 -0.004" rpy="0 0 0"/>
  </joint>
  <link name="caster_back_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.005"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.006"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.006"/></geometry>
    </collision>
  </link>

  <joint name="wheel_left_guard_joint" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_left_guard"/>
    <origin xyz="0.0 0.080 0.023" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="wheel_left_guard">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
    </collision>
  </link>

  <joint name="wheel_right_guard_joint" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_right_guard"/>
    <origin xyz="0.0 -0.080 0.023" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="wheel_right_guard">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.033" length="0.018"/></geometry>
    </collision>
  </link>

  <joint name="scan_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base_scan"/>
    <origin xyz="-0.032 0 0.172" rpy="0 0 0"/>
  </joint>
  <link name="base_scan">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.114"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0105" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.031"/></geometry>
      <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0105" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.031"/></geometry>
    </collision>
  </link>
</robot>
