<?xml version="1.0"?>
<!--
  A 4-axis SCARA of the paper's robot class (Samsung SM5: 4 axes, about 550 mm reach), with a
  stereo head at the tool looking straight down. Figures (see models/README.md for the sources and
  the reasoning): shoulder-elbow 325 mm, elbow-quill 225 mm (550 mm reach), quill stroke 330 mm,
  joint ranges +-152 deg, +-147.5 deg, 0-330 mm, +-360 deg; speeds 7.3 rad/s, 12.2 rad/s, 1.1 m/s,
  35 rad/s; a 6 kg-class arm. SI units.

  Frames: base on the world (welded by the loader), shoulder axis at z = 0.40 m; the quill's
  prismatic axis points down (q3 > 0 lowers the tool); "stereo_head" is the head frame C of the
  paper: 70 mm below the tool flange, +z down along the optical axes, +x along the baseline = the
  tool's x axis.
-->
<robot name="scara">
  <material name="grey"><color rgba="0.75 0.76 0.78 1"/></material>
  <material name="blue"><color rgba="0.20 0.35 0.65 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.17 1"/></material>

  <link name="base">
    <inertial>
      <origin xyz="0 0 0.18"/>
      <mass value="15.0"/>
      <inertia ixx="0.22" ixy="0" ixz="0" iyy="0.22" iyz="0" izz="0.075"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.17"/>
      <geometry><cylinder radius="0.10" length="0.34"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <!-- Arm 1: 325 mm, about 8 kg, its centre of mass a little inside the midpoint. -->
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0"/>
      <mass value="8.0"/>
      <!-- The inertia of a 0.40 x 0.12 x 0.10 m box about its centre. -->
      <inertia ixx="0.0163" ixy="0" ixz="0" iyy="0.1133" iyz="0" izz="0.1163"/>
    </inertial>
    <visual>
      <origin xyz="0.1625 0 0"/>
      <geometry><box size="0.425 0.12 0.08"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.40"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6529" upper="2.6529" velocity="7.33" effort="150"/>
    <dynamics damping="0.5"/>
  </joint>

  <!-- Arm 2: 225 mm, about 5 kg (it carries the quill's drives); inertia of a 0.30 x 0.10 x 0.08 m box. -->
  <link name="link2">
    <inertial>
      <origin xyz="0.10 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.0068" ixy="0" ixz="0" iyy="0.0402" iyz="0" izz="0.0417"/>
    </inertial>
    <visual>
      <origin xyz="0.1125 0 0.08"/>
      <geometry><box size="0.325 0.10 0.08"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.325 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5744" upper="2.5744" velocity="12.2" effort="60"/>
    <dynamics damping="0.2"/>
  </joint>

  <!-- The quill (ball-screw spline shaft): 1.5 kg, 20 mm diameter, 450 mm long. -->
  <link name="quill">
    <inertial>
      <origin xyz="0 0 0.225"/>
      <mass value="1.5"/>
      <inertia ixx="0.0254" ixy="0" ixz="0" iyy="0.0254" iyz="0" izz="0.000075"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.225"/>
      <geometry><cylinder radius="0.010" length="0.45"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="quill" type="prismatic">
    <parent link="link2"/>
    <child link="quill"/>
    <origin xyz="0.225 0 -0.10"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0.0" upper="0.33" velocity="1.1" effort="150"/>
    <dynamics damping="5.0"/>
  </joint>

  <!-- Wrist, tool flange and the stereo head (two cameras on a 130 mm bar): about 1 kg. -->
  <link name="tool">
    <inertial>
      <origin xyz="0 0 -0.05"/>
      <mass value="1.0"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0030" iyz="0" izz="0.0030"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02"/>
      <geometry><cylinder radius="0.025" length="0.04"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.055"/>
      <geometry><box size="0.20 0.05 0.03"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="-0.065 0 -0.07"/>
      <geometry><cylinder radius="0.012" length="0.02"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="0.065 0 -0.07"/>
      <geometry><cylinder radius="0.012" length="0.02"/></geometry>
      <material name="dark"/>
    </visual>
  </link>

  <joint name="wrist" type="revolute">
    <parent link="quill"/>
    <child link="tool"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" velocity="34.9" effort="10"/>
    <dynamics damping="0.02"/>
  </joint>

  <link name="stereo_head"/>

  <joint name="head_mount" type="fixed">
    <parent link="tool"/>
    <child link="stereo_head"/>
    <origin xyz="0 0 -0.07" rpy="3.141592653589793 0 0"/>
  </joint>

  <transmission type="SimpleTransmission" name="shoulder_transmission">
    <actuator name="shoulder_motor"/>
    <joint name="shoulder"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_transmission">
    <actuator name="elbow_motor"/>
    <joint name="elbow"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="quill_transmission">
    <actuator name="quill_motor"/>
    <joint name="quill"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_transmission">
    <actuator name="wrist_motor"/>
    <joint name="wrist"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
