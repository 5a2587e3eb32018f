<?xml version="1.0"?>
<!-- Test hand of tests/test_sim.py: two flat 12 x 12 mm pads (4 mm thick) on prismatic slides along
     +/- y, facing each other across the palm frame's origin. q = 0 puts each pad face 28 mm from the
     origin; q = 0.018 m brings the faces to y = -/+ 10 mm, the sides of a 20 mm cube at the origin. -->
<robot name="pinch_gripper">
  <link name="palm">
    <inertial>
      <origin xyz="0 0 0.04"/>
      <mass value="0.2"/>
      <inertia ixx="1.2e-4" ixy="0" ixz="0" iyy="2.2e-5" iyz="0" izz="1.2e-4"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.04"/>
      <geometry><box size="0.03 0.08 0.02"/></geometry>
    </collision>
  </link>
  <link name="thumb_pad">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="2.5e-7" ixy="0" ixz="0" iyy="2.4e-7" iyz="0" izz="2.5e-7"/>
    </inertial>
    <collision>
      <geometry><box size="0.012 0.004 0.012"/></geometry>
    </collision>
  </link>
  <link name="index_pad">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="2.5e-7" ixy="0" ixz="0" iyy="2.4e-7" iyz="0" izz="2.5e-7"/>
    </inertial>
    <collision>
      <geometry><box size="0.012 0.004 0.012"/></geometry>
    </collision>
  </link>
  <link name="thumb_tip"/>
  <link name="index_tip"/>
  <joint name="thumb_slide" type="prismatic">
    <parent link="palm"/>
    <child link="thumb_pad"/>
    <origin xyz="0 -0.03 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.03" effort="20" velocity="0.5"/>
  </joint>
  <joint name="index_slide" type="prismatic">
    <parent link="palm"/>
    <child link="index_pad"/>
    <origin xyz="0 0.03 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.03" effort="20" velocity="0.5"/>
  </joint>
  <joint name="thumb_tip_joint" type="fixed">
    <parent link="thumb_pad"/>
    <child link="thumb_tip"/>
    <origin xyz="0 0.002 0"/>
  </joint>
  <joint name="index_tip_joint" type="fixed">
    <parent link="index_pad"/>
    <child link="index_tip"/>
    <origin xyz="0 -0.002 0"/>
  </joint>
</robot>
