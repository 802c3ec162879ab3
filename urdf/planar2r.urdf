<?xml version="1.0"?>
<!-- Planar 2R arm of the reference study: L1 = 0.10 m, L2 = 0.07 m. Joint limits = the study's joint domain (theta1 in [0, pi/2], theta2 in [0, pi]). Each joint origin carries the previous link's standard-DH Tz(d) Tx(a) Rx(alpha); joints rotate about z. -->
<robot name="planar2r">
  <link name="base_link"/>
  <link name="link1"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="1.5707963267948966" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link2"/>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.1 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="3.141592653589793" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="tool0"/>
  <joint name="tool0_joint" type="fixed">
    <parent link="link2"/>
    <child link="tool0"/>
    <origin xyz="0.07 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
</robot>
