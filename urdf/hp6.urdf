<?xml version="1.0"?>
<!-- Motoman HP6, standard DH of the Robotics Toolbox mdl_motomanHP6 (mastering pose q0 = [0, -pi/2, 0, 0, -pi/2, 0]). The model has no joint limits; chosen here: joints 1, 4, 6 the data-sheet S, R, T ranges (+-170, +-180, +-360 deg); joints 2, 3, 5 one full turn centred on the mastering pose ([-270, 90], [-180, 180], [-270, 90] deg), because the data-sheet L, U, B ranges are given in the controller convention whose signs relative to this DH model are not documented. Each joint origin carries the previous link's Tz(d) Tx(a) Rx(alpha); joints rotate about z. -->
<robot name="hp6">
  <link name="base_link"/>
  <link name="link1"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link2"/>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.15 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898038469" upper="1.5707963267948966" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link3"/>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.57 0.0 0.0" rpy="-3.141592653589793 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link4"/>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.155 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link5"/>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0.0 0.0 -0.635" rpy="1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898038469" upper="1.5707963267948966" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="link6"/>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="100.0" velocity="3.0"/>
  </joint>
  <link name="tool0"/>
  <joint name="tool0_joint" type="fixed">
    <parent link="link6"/>
    <child link="tool0"/>
    <origin xyz="0.0 0.0 -0.095" rpy="3.141592653589793 0.0 0.0"/>
  </joint>
</robot>
