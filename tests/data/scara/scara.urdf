<?xml version="1.0"?>
<!-- A 4-joint SCARA arm (RRPR) written for the tests: two revolute joints about the vertical axis (0.40 m and
     0.30 m links), a prismatic quill along it and a revolute tool spin about it; the tool's z axis stays vertical
     (pointing down) in every configuration; the spin joint turns a full circle, so every spin of a reachable
     target is reachable. -->
<robot name="scara_rrpr">
  <link name="base_link"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="quill"/>
  <link name="flange"/>
  <link name="tool0"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="100" velocity="3"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="100" velocity="3"/>
  </joint>
  <joint name="joint3" type="prismatic">
    <parent link="link2"/>
    <child link="quill"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.25" upper="0.0" effort="100" velocity="0.5"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="quill"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="20" velocity="6"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 -0.05" rpy="3.141592653589793 0 0"/>
  </joint>
</robot>
