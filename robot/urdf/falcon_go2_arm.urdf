<?xml version="1.0"?>
<!--
  FALCON embedded default robot: a Go2-sized quadruped with a 6-DoF arm (Airbot-Play-like) on its back.

  Frame conventions (every link): x forward, y left, z up; angles in radians, lengths in metres.
  Cameras (wrist_camera, head_camera, body_camera) look along their link's +x axis, +y left, +z up.

  Base: `trunk` is the root link, its frame at the centre of the 0.38 x 0.22 x 0.11 m trunk box. Legs FL, FR, RL, RR
  each have `*_hip_joint` (about x), `*_thigh_joint` (about y), `*_calf_joint` (about y); thigh and calf 0.213 m;
  `*_foot` frames are the centres of 0.022 m foot spheres. With all leg joints at zero the legs hang straight down
  (feet 0.426 m below the hips). Standing (trunk centre 0.30 m above the floor): thigh 0.8603, calf -1.7206, hip 0,
  feet directly under the hips, knees pointing backwards.

  Arm: `arm_base` is fixed on the trunk top, 0.06 m forward of the trunk centre. arm_joint1 yaw (z), arm_joint2
  shoulder pitch (y), arm_joint3 elbow pitch (y), arm_joint4 forearm roll (x), arm_joint5 wrist pitch (y),
  arm_joint6 tool roll (x); positive pitch turns the next link's +x towards -z (down) and +z towards +x (forward).
  Zero pose ("ready"): upper arm straight up (0.25 m), forearm and wrist pointing forward horizontally, tool axis
  (+x of gripper_base and ee) pointing forward, fingers opening along y; ee at (0.365, 0, 0.370) in arm_base.
  Reach from the shoulder (arm_joint2) to the tool point `ee`: 0.25 + 0.22 + 0.145 = 0.615 m (stretched).
  Gripper: gripper_left_joint / gripper_right_joint are prismatic, 0..0.04 m each (opening = their sum, 0..0.08 m).
  `ee` (tool centre point) lies on the tool axis between the fingertip pads.
-->
<robot name="falcon_go2_arm">
  <link name="trunk">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="6.92"/>
      <inertia ixx="0.107" ixy="0" ixz="0" iyy="0.098" iyz="0" izz="0.025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.38 0.22 0.11"/></geometry>
      <material name="trunk_0"><color rgba="0.22 0.23 0.25 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0.058" rpy="0 0 0"/>
      <geometry><box size="0.30 0.16 0.012"/></geometry>
      <material name="trunk_1"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.19 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.12 0.06"/></geometry>
      <material name="trunk_2"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.38 0.22 0.11"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.058" rpy="0 0 0"/>
      <geometry><box size="0.30 0.16 0.012"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.19 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.12 0.06"/></geometry>
    </collision>
  </link>
  <joint name="FL_hip_joint" type="revolute">
    <origin xyz="0.1934 0.0465 0" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="FL_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FL_hip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="0" ixz="0" iyy="0.00088" iyz="0" izz="0.00058"/>
    </inertial>
    <visual>
      <origin xyz="0 0.055 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
      <material name="FL_hip_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="FL_thigh_joint" type="revolute">
    <origin xyz="0 0.0955 0" rpy="0 0 0"/>
    <parent link="FL_hip"/>
    <child link="FL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="3.4907" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FL_thigh">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.0058" ixy="0" ixz="0" iyy="0.0059" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><box size="0.035 0.0245 0.213"/></geometry>
      <material name="FL_thigh_0"><color rgba="0.22 0.23 0.25 1"/></material>
    </visual>
  </link>
  <joint name="FL_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FL_thigh"/>
    <child link="FL_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="45.43" velocity="15.7"/>
  </joint>
  <link name="FL_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.213"/></geometry>
      <material name="FL_calf_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="FL_foot_joint" type="fixed">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FL_calf"/>
    <child link="FL_foot"/>
  </joint>
  <link name="FL_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
      <material name="FL_foot_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
    </collision>
  </link>
  <joint name="FR_hip_joint" type="revolute">
    <origin xyz="0.1934 -0.0465 0" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="FR_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FR_hip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="0" ixz="0" iyy="0.00088" iyz="0" izz="0.00058"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.055 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
      <material name="FR_hip_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="FR_thigh_joint" type="revolute">
    <origin xyz="0 -0.0955 0" rpy="0 0 0"/>
    <parent link="FR_hip"/>
    <child link="FR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="3.4907" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="FR_thigh">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.0058" ixy="0" ixz="0" iyy="0.0059" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><box size="0.035 0.0245 0.213"/></geometry>
      <material name="FR_thigh_0"><color rgba="0.22 0.23 0.25 1"/></material>
    </visual>
  </link>
  <joint name="FR_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FR_thigh"/>
    <child link="FR_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="45.43" velocity="15.7"/>
  </joint>
  <link name="FR_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.213"/></geometry>
      <material name="FR_calf_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="FR_foot_joint" type="fixed">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="FR_calf"/>
    <child link="FR_foot"/>
  </joint>
  <link name="FR_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
      <material name="FR_foot_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
    </collision>
  </link>
  <joint name="RL_hip_joint" type="revolute">
    <origin xyz="-0.1934 0.0465 0" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="RL_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RL_hip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="0" ixz="0" iyy="0.00088" iyz="0" izz="0.00058"/>
    </inertial>
    <visual>
      <origin xyz="0 0.055 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
      <material name="RL_hip_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="RL_thigh_joint" type="revolute">
    <origin xyz="0 0.0955 0" rpy="0 0 0"/>
    <parent link="RL_hip"/>
    <child link="RL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5236" upper="4.5379" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RL_thigh">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.0058" ixy="0" ixz="0" iyy="0.0059" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><box size="0.035 0.0245 0.213"/></geometry>
      <material name="RL_thigh_0"><color rgba="0.22 0.23 0.25 1"/></material>
    </visual>
  </link>
  <joint name="RL_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RL_thigh"/>
    <child link="RL_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="45.43" velocity="15.7"/>
  </joint>
  <link name="RL_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.213"/></geometry>
      <material name="RL_calf_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="RL_foot_joint" type="fixed">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RL_calf"/>
    <child link="RL_foot"/>
  </joint>
  <link name="RL_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
      <material name="RL_foot_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
    </collision>
  </link>
  <joint name="RR_hip_joint" type="revolute">
    <origin xyz="-0.1934 -0.0465 0" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="RR_hip"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RR_hip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.678"/>
      <inertia ixx="0.00048" ixy="0" ixz="0" iyy="0.00088" iyz="0" izz="0.00058"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.055 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.046" length="0.04"/></geometry>
      <material name="RR_hip_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="RR_thigh_joint" type="revolute">
    <origin xyz="0 -0.0955 0" rpy="0 0 0"/>
    <parent link="RR_hip"/>
    <child link="RR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5236" upper="4.5379" effort="23.7" velocity="30.1"/>
  </joint>
  <link name="RR_thigh">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="1.152"/>
      <inertia ixx="0.0058" ixy="0" ixz="0" iyy="0.0059" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><box size="0.035 0.0245 0.213"/></geometry>
      <material name="RR_thigh_0"><color rgba="0.22 0.23 0.25 1"/></material>
    </visual>
  </link>
  <joint name="RR_calf_joint" type="revolute">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RR_thigh"/>
    <child link="RR_calf"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7227" upper="-0.83776" effort="45.43" velocity="15.7"/>
  </joint>
  <link name="RR_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.154"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="3e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.213"/></geometry>
      <material name="RR_calf_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
  </link>
  <joint name="RR_foot_joint" type="fixed">
    <origin xyz="0 0 -0.213" rpy="0 0 0"/>
    <parent link="RR_calf"/>
    <child link="RR_foot"/>
  </joint>
  <link name="RR_foot">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.04"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
      <material name="RR_foot_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.022"/></geometry>
    </collision>
  </link>
  <joint name="head_camera_joint" type="fixed">
    <origin xyz="0.215 0 -0.02" rpy="0 0.25 0"/>
    <parent link="trunk"/>
    <child link="head_camera"/>
  </joint>
  <link name="head_camera">
    <visual>
      <origin xyz="-0.01 0 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.09 0.025"/></geometry>
      <material name="head_camera_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.001 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.008" length="0.004"/></geometry>
      <material name="head_camera_1"><color rgba="0.05 0.05 0.20 1"/></material>
    </visual>
  </link>
  <joint name="body_camera_mast_joint" type="fixed">
    <origin xyz="-0.10 0 0.055" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="body_camera_mast"/>
  </joint>
  <link name="body_camera_mast">
    <visual>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.2"/></geometry>
      <material name="body_camera_mast_0"><color rgba="0.75 0.76 0.78 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <geometry><cylinder radius="0.012" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="body_camera_joint" type="fixed">
    <origin xyz="0 0 0.21" rpy="0 0.45 0"/>
    <parent link="body_camera_mast"/>
    <child link="body_camera"/>
  </joint>
  <link name="body_camera">
    <visual>
      <origin xyz="-0.015 0 0" rpy="0 0 0"/>
      <geometry><box size="0.03 0.10 0.03"/></geometry>
      <material name="body_camera_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.001 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.01" length="0.004"/></geometry>
      <material name="body_camera_1"><color rgba="0.05 0.05 0.20 1"/></material>
    </visual>
  </link>
  <joint name="arm_base_joint" type="fixed">
    <origin xyz="0.06 0 0.055" rpy="0 0 0"/>
    <parent link="trunk"/>
    <child link="arm_base"/>
  </joint>
  <link name="arm_base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.05"/></geometry>
      <material name="arm_base_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint1" type="revolute">
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <parent link="arm_base"/>
    <child link="arm_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="18.0" velocity="3.14"/>
  </joint>
  <link name="arm_link1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0006" ixy="0" ixz="0" iyy="0.0006" iyz="0" izz="0.0005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.042" length="0.07"/></geometry>
      <material name="arm_link1_0"><color rgba="0.92 0.92 0.90 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.042" length="0.07"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint2" type="revolute">
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
    <parent link="arm_link1"/>
    <child link="arm_link2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="2.2" effort="18.0" velocity="3.14"/>
  </joint>
  <link name="arm_link2">
    <inertial>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.0004"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="arm_link2_0"><color rgba="0.95 0.45 0.10 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.25"/></geometry>
      <material name="arm_link2_1"><color rgba="0.92 0.92 0.90 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.25"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint3" type="revolute">
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
    <parent link="arm_link2"/>
    <child link="arm_link3"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7" upper="1.4" effort="18.0" velocity="3.14"/>
  </joint>
  <link name="arm_link3">
    <inertial>
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.035" length="0.08"/></geometry>
      <material name="arm_link3_0"><color rgba="0.95 0.45 0.10 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.045 0.045"/></geometry>
      <material name="arm_link3_1"><color rgba="0.92 0.92 0.90 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.035" length="0.08"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.045 0.045"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint4" type="revolute">
    <origin xyz="0.12 0 0" rpy="0 0 0"/>
    <parent link="arm_link3"/>
    <child link="arm_link4"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.9" upper="2.9" effort="6.0" velocity="4.0"/>
  </joint>
  <link name="arm_link4">
    <inertial>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0003"/>
    </inertial>
    <visual>
      <origin xyz="0.05 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.022" length="0.1"/></geometry>
      <material name="arm_link4_0"><color rgba="0.92 0.92 0.90 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.05 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.022" length="0.1"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint5" type="revolute">
    <origin xyz="0.10 0 0" rpy="0 0 0"/>
    <parent link="arm_link4"/>
    <child link="arm_link5"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.9" upper="1.9" effort="6.0" velocity="4.0"/>
  </joint>
  <link name="arm_link5">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.025" length="0.055"/></geometry>
      <material name="arm_link5_0"><color rgba="0.95 0.45 0.10 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.025 0 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.035 0.035"/></geometry>
      <material name="arm_link5_1"><color rgba="0.92 0.92 0.90 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.025" length="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.025 0 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.035 0.035"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint6" type="revolute">
    <origin xyz="0.05 0 0" rpy="0 0 0"/>
    <parent link="arm_link5"/>
    <child link="arm_link6"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.0" upper="3.0" effort="6.0" velocity="4.0"/>
  </joint>
  <link name="arm_link6">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3e-05" ixy="0" ixz="0" iyy="3e-05" iyz="0" izz="3e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.025" length="0.02"/></geometry>
      <material name="arm_link6_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.01 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.025" length="0.02"/></geometry>
    </collision>
  </link>
  <joint name="gripper_base_joint" type="fixed">
    <origin xyz="0.02 0 0" rpy="0 0 0"/>
    <parent link="arm_link6"/>
    <child link="gripper_base"/>
  </joint>
  <link name="gripper_base">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0003"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.11 0.045"/></geometry>
      <material name="gripper_base_0"><color rgba="0.08 0.08 0.09 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.11 0.045"/></geometry>
    </collision>
  </link>
  <joint name="gripper_left_joint" type="prismatic">
    <origin xyz="0.04 0 0" rpy="0 0 0"/>
    <parent link="gripper_base"/>
    <child link="gripper_left_finger"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" effort="20.0" velocity="0.1"/>
  </joint>
  <link name="gripper_left_finger">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.02"/></geometry>
      <material name="gripper_left_finger_0"><color rgba="0.75 0.76 0.78 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.025 0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.02"/></geometry>
    </collision>
  </link>
  <joint name="gripper_right_joint" type="prismatic">
    <origin xyz="0.04 0 0" rpy="0 0 0"/>
    <parent link="gripper_base"/>
    <child link="gripper_right_finger"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.04" effort="20.0" velocity="0.1"/>
  </joint>
  <link name="gripper_right_finger">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.025 -0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.02"/></geometry>
      <material name="gripper_right_finger_0"><color rgba="0.75 0.76 0.78 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.025 -0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.02"/></geometry>
    </collision>
  </link>
  <joint name="ee_joint" type="fixed">
    <origin xyz="0.075 0 0" rpy="0 0 0"/>
    <parent link="gripper_base"/>
    <child link="ee"/>
  </joint>
  <link name="ee">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.004"/></geometry>
      <material name="ee_0"><color rgba="0.9 0.1 0.1 1"/></material>
    </visual>
  </link>
  <joint name="wrist_camera_joint" type="fixed">
    <origin xyz="0.0 0 0.045" rpy="0 0.4 0"/>
    <parent link="gripper_base"/>
    <child link="wrist_camera"/>
  </joint>
  <link name="wrist_camera">
    <visual>
      <origin xyz="-0.0125 0 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.06 0.02"/></geometry>
      <material name="wrist_camera_0"><color rgba="0.02 0.02 0.02 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.001 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.007" length="0.004"/></geometry>
      <material name="wrist_camera_1"><color rgba="0.05 0.05 0.20 1"/></material>
    </visual>
  </link>
</robot>
