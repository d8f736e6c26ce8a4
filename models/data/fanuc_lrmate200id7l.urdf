<?xml version="1.0"?>
<!-- FANUC LR Mate 200iD/7L: written by handover.models.make_data; do not edit. -->
<!-- Source: ros-industrial/fanuc melodic-devel 8fee5e3, fanuc_lrmate200id_support/urdf/lrmate200id7l_macro.xacro (last changed f5eaff9, 2020-08-07); limits per FANUC LR Mate 200iD Operator's Manual B-83494EN/03 as stated in package.xml. /7L lengths (joint_3 z 0.440, joint_5 x 0.420) and /7L speeds, not the base 200iD's. -->
<robot name="fanuc_lrmate200id7l">
  <link name="base_link"/>
  <link name="link_1"/>
  <link name="link_2"/>
  <link name="link_3"/>
  <link name="link_4"/>
  <link name="link_5"/>
  <link name="link_6"/>
  <link name="base"/>
  <link name="flange"/>
  <link name="tool0"/>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0.0 0.0 0.33" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.96706" upper="2.96706" effort="0" velocity="6.457718"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.05 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-1.745329" upper="2.530727" effort="0" velocity="5.410521"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.0 0.0 0.44" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 -1.0 0.0"/>
    <limit lower="-1.22173" upper="3.717551" effort="0" velocity="7.15585"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.0 0.0 0.035" rpy="0.0 0.0 0.0"/>
    <axis xyz="-1.0 0.0 0.0"/>
    <limit lower="-3.316126" upper="3.316126" effort="0" velocity="9.599311"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.42 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 -1.0 0.0"/>
    <limit lower="-2.181662" upper="2.181662" effort="0" velocity="9.512044"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.08 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="-1.0 0.0 0.0"/>
    <limit lower="-6.283185" upper="6.283185" effort="0" velocity="17.453293"/>
  </joint>
  <joint name="base_link-base" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0.0 0.0 0.33" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="link_6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0.0 0.0 0.0" rpy="3.141592653589793 -1.5707963267948966 0.0"/>
  </joint>
</robot>
