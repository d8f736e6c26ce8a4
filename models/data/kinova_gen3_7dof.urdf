<?xml version="1.0"?>
<!-- Kinova Gen3 7-DoF: written by handover.models.make_data; do not edit. -->
<!-- Source: Kinovarobotics/ros2_kortex 1fdbef3, kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro (use_external_cable:=false: joints 1/3/5/7 continuous); J2/J4/J6 limits per the Gen3 User Guide (ros2_kortex PR #241). The rpy values 3.1416 / 1.5708 are the xacro's own literals. -->
<robot name="kinova_gen3_7dof">
  <link name="base_link"/>
  <link name="shoulder_link"/>
  <link name="half_arm_1_link"/>
  <link name="half_arm_2_link"/>
  <link name="forearm_link"/>
  <link name="spherical_wrist_1_link"/>
  <link name="spherical_wrist_2_link"/>
  <link name="bracelet_link"/>
  <link name="end_effector_link"/>
  <joint name="joint_1" type="continuous">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0.0 0.0 0.15643" rpy="3.1416 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="0" velocity="1.3963"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="shoulder_link"/>
    <child link="half_arm_1_link"/>
    <origin xyz="0.0 0.005375 -0.12838" rpy="1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.24" upper="2.24" effort="0" velocity="1.3963"/>
  </joint>
  <joint name="joint_3" type="continuous">
    <parent link="half_arm_1_link"/>
    <child link="half_arm_2_link"/>
    <origin xyz="0.0 -0.21038 -0.006375" rpy="-1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="0" velocity="1.3963"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="half_arm_2_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.0 0.006375 -0.21038" rpy="1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.57" upper="2.57" effort="0" velocity="1.3963"/>
  </joint>
  <joint name="joint_5" type="continuous">
    <parent link="forearm_link"/>
    <child link="spherical_wrist_1_link"/>
    <origin xyz="0.0 -0.20843 -0.006375" rpy="-1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="0" velocity="1.2218"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="spherical_wrist_1_link"/>
    <child link="spherical_wrist_2_link"/>
    <origin xyz="0.0 0.00017505 -0.10593" rpy="1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.09" upper="2.09" effort="0" velocity="1.2218"/>
  </joint>
  <joint name="joint_7" type="continuous">
    <parent link="spherical_wrist_2_link"/>
    <child link="bracelet_link"/>
    <origin xyz="0.0 -0.10593 -0.00017505" rpy="-1.5708 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="0" velocity="1.2218"/>
  </joint>
  <joint name="end_effector" type="fixed">
    <parent link="bracelet_link"/>
    <child link="end_effector_link"/>
    <origin xyz="0.0 0.0 -0.061525" rpy="3.141592653589793 0.0 0.0"/>
  </joint>
</robot>
