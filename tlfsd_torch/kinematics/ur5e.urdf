<?xml version="1.0"?>
<!--
  Universal Robots UR5e, kinematic model only (no meshes, no inertias), written for tlfsd_torch
  from Universal Robots' published standard Denavit-Hartenberg parameters:
    "DH Parameters for calculations of kinematics and dynamics", Universal Robots support article
    (UR5e: d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 m,
     alpha = pi/2, 0, 0, pi/2, -pi/2, 0; theta offsets all 0).
  Joint limits from the UR5e technical specification (e-Series data sheet): working range +-360 deg
  for every joint, maximum speed 180 deg/s for every joint; rated torques 150 Nm (base, shoulder,
  elbow; size-3 joints) and 28 Nm (wrists; size-1 joints). (ROS ur_description's
  config/ur5e/joint_limits.yaml gives the same numbers, except that it narrows the elbow to +-180 deg
  to keep the arm out of self-collision; pass joint_limits= to tlfsd_torch.kinematics.UR5e for that.)

  Frames
  - base_link: the root, ROS REP-103 convention (as in ROS ur_description).
  - base: Universal Robots' controller "Base" frame = DH frame 0 (the frame of the DH tables, of the
    teach pendant and of RTDE's actual_TCP_pose); rotated by pi about z relative to base_link.
  - shoulder_link ... wrist_3_link: the child link of joint i is DH frame i-1 rotated by q_i about
    its z axis; the next joint's origin carries the rest of the DH step, Trans(a_i, 0, d_i) Rot_x(alpha_i).
    (These intermediate frames follow this construction, not ur_description's link frames.)
  - tool0: DH frame 6 exactly (z out of the flange), i.e. UR's tool flange with zero TCP offset.
  Standard DH step i: A_i = Rot_z(q_i) Trans_z(d_i) Trans_x(a_i) Rot_x(alpha_i).
  URDF origin: Trans(xyz) Rot_z(yaw) Rot_y(pitch) Rot_x(roll).
-->
<robot name="ur5e">
  <link name="base_link"/>
  <link name="base"/>
  <link name="shoulder_link"/>
  <link name="upper_arm_link"/>
  <link name="forearm_link"/>
  <link name="wrist_1_link"/>
  <link name="wrist_2_link"/>
  <link name="wrist_3_link"/>
  <link name="tool0"/>

  <joint name="base_link-base_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>

  <!-- joint 1: rotates DH frame 0 about z0 -->
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150.0"/>
  </joint>

  <!-- joint 2: origin = Trans_z(d1) Rot_x(alpha1 = pi/2) -->
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.1625" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150.0"/>
  </joint>

  <!-- joint 3: origin = Trans_x(a2) -->
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150.0"/>
  </joint>

  <!-- joint 4: origin = Trans_x(a3) -->
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.3922 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28.0"/>
  </joint>

  <!-- joint 5: origin = Trans_z(d4) Rot_x(alpha4 = pi/2) -->
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.1333" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28.0"/>
  </joint>

  <!-- joint 6: origin = Trans_z(d5) Rot_x(alpha5 = -pi/2) -->
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.0997" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28.0"/>
  </joint>

  <!-- tool0 = DH frame 6: Trans_z(d6), alpha6 = 0 -->
  <joint name="wrist_3-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0996" rpy="0 0 0"/>
  </joint>
</robot>
