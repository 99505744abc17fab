<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820, seven revolute joints (S-R-S: shoulder at link2, elbow at link4,
     wrist at link6), fixed base, z up.

     Source of the numbers: the iiwa14 description of the IFL-CAMP iiwa_stack
     (iiwa_description/urdf/iiwa14.xacro), which uses KUKA's published kinematics
     (d1 = 0.36 m, d3 = 0.42 m, d5 = 0.40 m, d7 = 0.126 m to the flange; joint origins and
     axes below exactly as there) and per-link mass, centre of mass and principal inertia
     estimates (masses 4, 4, 3, 2.7, 1.7, 1.8, 0.3 kg). The joint limits are KUKA's datasheet
     values (rlfj does not enforce them). The flange frame tool0 is massless.

     Geometry is primitive (cylinders and spheres, no meshes), roughly the robot's size.
     Joint stiffness and rotor inertia are not URDF concepts: the scenario gives them. -->
<robot name="iiwa14">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="orange"><color rgba="1.0 0.42 0.04 1"/></material>

  <link name="link0">
    <inertial>
      <origin xyz="-0.1 0 0.07"/>
      <mass value="5.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.079"/>
      <geometry><cylinder radius="0.11" length="0.157"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 -0.03 0.12"/>
      <mass value="4.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.02"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1"/>
      <geometry><cylinder radius="0.09" length="0.2"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.0003 0.059 0.042"/>
      <mass value="4.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.018" iyz="0" izz="0.044"/>
    </inertial>
    <visual>
      <origin xyz="0 0.1 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.09" length="0.2"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <geometry><sphere radius="0.1"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0 0.03 0.13"/>
      <mass value="3.0"/>
      <inertia ixx="0.08" ixy="0" ixz="0" iyy="0.075" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.108"/>
      <geometry><cylinder radius="0.075" length="0.215"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0 0.067 0.034"/>
      <mass value="2.7"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.029"/>
    </inertial>
    <visual>
      <origin xyz="0 0.092 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.075" length="0.184"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <geometry><sphere radius="0.085"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0.0001 0.021 0.076"/>
      <mass value="1.7"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.018" iyz="0" izz="0.005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.108"/>
      <geometry><cylinder radius="0.065" length="0.215"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0 0.0006 0.0004"/>
      <mass value="1.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.0036" iyz="0" izz="0.0047"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.075"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <link name="link7">
    <inertial>
      <origin xyz="0 0 0.02"/>
      <mass value="0.3"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0225"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="tool0"/>

  <joint name="joint1" type="revolute">
    <parent link="link0"/><child link="link1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="320" velocity="1.483"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.2025" rpy="1.57079632679 0 3.14159265359"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="320" velocity="1.483"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0.2045 0" rpy="1.57079632679 0 3.14159265359"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="176" velocity="1.745"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.2155" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="176" velocity="1.309"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0.1845 0" rpy="-1.57079632679 3.14159265359 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="110" velocity="2.269"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.2155" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="40" velocity="2.356"/>
  </joint>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0 0.081 0" rpy="-1.57079632679 3.14159265359 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="40" velocity="2.356"/>
  </joint>
  <joint name="tool0_fixed" type="fixed">
    <parent link="link7"/><child link="tool0"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
</robot>
