<?xml version="1.0"?>
<!-- p2popt's own kinematic model of the UFACTORY xArm7, written from the published kinematic and
     actuator facts (joint frames, ranges, link masses, speed limit). Collision and visual geometry:
     one capsule per link, written as a <cylinder> of the capsule's radius and segment length (URDF has
     no capsule); p2popt's arm loader reads every such cylinder as a capsule (hemispherical caps).
     Inertias: solid cylinders of the capsule's size with the published link masses. -->
<robot name="xarm7">
  <material name="xarm_white"><color rgba="0.9 0.9 0.9 1"/></material>
  <link name="link_base">
    <inertial>
      <origin xyz="0 0 0.1125" rpy="0 0 0"/>
      <mass value="0.88556"/>
      <inertia ixx="3.964726e-03" ixy="0.000000e+00" ixz="0.000000e+00" iyy="3.964726e-03" iyz="0.000000e+00" izz="1.106950e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1125" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.05" length="0.115"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.1125" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.05" length="0.115"/></geometry>
    </collision>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="2.382"/>
      <inertia ixx="9.428750e-03" ixy="0.000000e+00" ixz="0.000000e+00" iyy="9.428750e-03" iyz="0.000000e+00" izz="2.977500e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.05" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 -0.1465 0" rpy="0 0 0"/>
      <mass value="1.869"/>
      <inertia ixx="2.464479e-02" ixy="0.000000e+00" ixz="0.000000e+00" iyy="2.153088e-03" iyz="0.000000e+00" izz="2.464479e-02"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.1465 0" rpy="0 -1.57079633 3.14159265"/>
      <geometry><cylinder radius="0.048" length="0.293"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.1465 0" rpy="0 -1.57079633 3.14159265"/>
      <geometry><cylinder radius="0.048" length="0.293"/></geometry>
    </collision>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.02625 0 -0.03" rpy="0 0 0"/>
      <mass value="1.6383"/>
      <inertia ixx="3.416501e-03" ixy="0.000000e+00" ixz="-1.538007e-03" iyy="4.762258e-03" iyz="0.000000e+00" izz="3.004535e-03"/>
    </inertial>
    <visual>
      <origin xyz="0.02625 0 -0.03" rpy="0.71883 -0 1.57079633"/>
      <geometry><cylinder radius="0.045" length="0.0797261"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0.02625 0 -0.03" rpy="0.71883 -0 1.57079633"/>
      <geometry><cylinder radius="0.045" length="0.0797261"/></geometry>
    </collision>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0.03875 -0.17125 0" rpy="0 0 0"/>
      <mass value="1.7269"/>
      <inertia ixx="2.756024e-02" ixy="5.840616e-03" ixz="0.000000e+00" iyy="3.070085e-03" iyz="0.000000e+00" izz="2.888184e-02"/>
    </inertial>
    <visual>
      <origin xyz="0.03875 -0.17125 0" rpy="0 -1.57079633 3.14159265"/>
      <geometry><cylinder radius="0.045" length="0.351159"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0.03875 -0.17125 0" rpy="0 -1.57079633 3.14159265"/>
      <geometry><cylinder radius="0.045" length="0.351159"/></geometry>
    </collision>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 -0.035" rpy="0 0 0"/>
      <mass value="1.3203"/>
      <inertia ixx="3.485042e-03" ixy="0.000000e+00" ixz="0.000000e+00" iyy="3.485042e-03" iyz="0.000000e+00" izz="1.336804e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.035" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.035" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
    </collision>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0.038 0.0485 0" rpy="0 0 0"/>
      <mass value="1.325"/>
      <inertia ixx="3.744628e-03" ixy="-2.018292e-03" ixz="0.000000e+00" iyy="2.749992e-03" iyz="0.000000e+00" izz="5.325971e-03"/>
    </inertial>
    <visual>
      <origin xyz="0.038 0.0485 0" rpy="0 1.57079633 0"/>
      <geometry><cylinder radius="0.042" length="0.123227"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0.038 0.0485 0" rpy="0 1.57079633 0"/>
      <geometry><cylinder radius="0.042" length="0.123227"/></geometry>
    </collision>
  </link>
  <link name="link7">
    <inertial>
      <origin xyz="0 0 -0.019" rpy="0 0 0"/>
      <mass value="0.17"/>
      <inertia ixx="2.153900e-04" ixy="0.000000e+00" ixz="0.000000e+00" iyy="2.153900e-04" iyz="0.000000e+00" izz="1.360000e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.019" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.04" length="0.022"/></geometry>
      <material name="xarm_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.019" rpy="0 -0 1.57079633"/>
      <geometry><cylinder radius="0.04" length="0.022"/></geometry>
    </collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="link_base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.267" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="50" velocity="3.14159"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.059" upper="2.0944" effort="50" velocity="3.14159"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 -0.293 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="30" velocity="3.14159"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.0525 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.19198" upper="3.927" effort="30" velocity="3.14159"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0.0775 -0.3425 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="30" velocity="3.14159"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.69297" upper="3.14159" effort="20" velocity="3.14159"/>
  </joint>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0.076 0.097 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28319" upper="6.28319" effort="20" velocity="3.14159"/>
  </joint>
</robot>
