<?xml version="1.0"?>
<!-- A small differential-drive robot (about the size of an AgileX LIMO or a Clearpath Dingo-S
     scaled down): a 0.26 m x 0.20 m chassis of 2.5 kg, two driven wheels of radius 0.05 m on a
     0.16 m track, and a rear ball caster. The base frame is at the middle of the wheel axle, at
     axle height, x forward: the pose (x, y, yaw) the world publishes is the axle centre, as the
     unicycle model assumes. Wheel speed and torque limits are applied by the world engine from
     the world file ([unicycle] wheel_speed_limit, [pybullet] wheel_torque). -->
<robot name="diffbot">
  <material name="body"><color rgba="0.15 0.35 0.75 1"/></material>
  <material name="tyre"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="caster"><color rgba="0.6 0.6 0.6 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="-0.03 0 0.03"/>
      <geometry><box size="0.26 0.20 0.06"/></geometry>
      <material name="body"/>
    </visual>
    <visual>
      <!-- a heading marker on the front -->
      <origin xyz="0.08 0 0.065"/>
      <geometry><box size="0.06 0.04 0.01"/></geometry>
      <material name="tyre"/>
    </visual>
    <collision>
      <origin xyz="-0.03 0 0.03"/>
      <geometry><box size="0.26 0.20 0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.03 0 0.03"/>
      <mass value="2.5"/>
      <inertia ixx="0.0091" ixy="0" ixz="0" iyy="0.0148" iyz="0" izz="0.0224"/>
    </inertial>
  </link>

  <link name="left_wheel">
    <visual>
      <origin rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.025"/></geometry>
      <material name="tyre"/>
    </visual>
    <collision>
      <origin rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.025"/></geometry>
    </collision>
    <inertial>
      <mass value="0.15"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.00019" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.08 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="right_wheel">
    <visual>
      <origin rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.025"/></geometry>
      <material name="tyre"/>
    </visual>
    <collision>
      <origin rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.025"/></geometry>
    </collision>
    <inertial>
      <mass value="0.15"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.00019" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.08 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="caster">
    <visual>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="caster"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.025"/></geometry>
    </collision>
    <inertial>
      <mass value="0.05"/>
      <inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.00001"/>
    </inertial>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster"/>
    <origin xyz="-0.12 0 -0.025"/>
  </joint>
</robot>
