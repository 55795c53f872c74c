<?xml version="1.0"?>
<!--
  ABB YuMi IRB 14000, right arm only, with Botany-Bot's ring inspection tool.

  Written for Botany-Bot from the kinematic facts (joint origins, axes, limits, speeds) of the
  public description of the robot; geometry, masses and the tool are ours.

  Frames: yumi_base_link -> yumi_body -> link_1_r ... link_7_r -> gripper_r_base (the flange)
          -> ring_tool (same frame as the flange) -> tcp_r (ring centre).
  Joint order below is the KINEMATIC order 1, 2, 7, 3, 4, 5, 6.  The controller (RAPID/EGM)
  orders the arm [rax_1..rax_6, eax_a] with joint_7_r as eax_a: see drivers/yumi_joint_order.py.

  Collision geometry: every <collision> cylinder is read by sim/arm.py as a CAPSULE (its axis
  segment plus its radius, i.e. with round caps), which is how the joint housings look.
  Visual geometry equals collision geometry.

  Masses and inertias are rough estimates (solid cylinders of a ~4 kg arm) so that tools which
  insist on inertias load the model; they are NOT for dynamics.  Effort limits are not in our
  facts either: the values are placeholders that nothing in Botany-Bot uses.

  The tool's numbers are repeated in config/robots/ring_tool.yaml; a test keeps them equal.
-->
<robot name="yumi_right">

  <link name="yumi_base_link"/>

  <joint name="yumi_base_link_to_body" type="fixed">
    <parent link="yumi_base_link"/>
    <child link="yumi_body"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Body: one coarse vertical cylinder (a guess; the torso's shape is not in our facts).
       sim/arm.py leaves static links out of link_capsules() unless asked. -->
  <link name="yumi_body">
    <inertial><origin xyz="-0.05 0 0.21" rpy="0 0 0"/><mass value="25.0"/><inertia ixx="6.175e-01" ixy="0" ixz="0" iyy="6.175e-01" iyz="0" izz="5.000e-01"/></inertial>
    <visual name="torso"><origin xyz="-0.05 0 0.21" rpy="0 0 0"/><geometry><cylinder radius="0.2" length="0.42"/></geometry></visual>
    <collision name="torso"><origin xyz="-0.05 0 0.21" rpy="0 0 0"/><geometry><cylinder radius="0.2" length="0.42"/></geometry></collision>
  </link>

  <!-- joint_1_r: ±168.5° -->
  <joint name="joint_1_r" type="revolute">
    <parent link="yumi_body"/>
    <child link="link_1_r"/>
    <origin xyz="0.05355 -0.0725 0.41492" rpy="-0.9795 -0.5682 -2.3155"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94088" upper="2.94088" velocity="3.1416" effort="20"/>
  </joint>

  <link name="link_1_r">
    <inertial><origin xyz="0.015 0 0.05" rpy="0 0.291457 0"/><mass value="0.9"/><inertia ixx="1.380e-03" ixy="0" ixz="0" iyy="1.380e-03" iyz="0" izz="1.125e-03"/></inertial>
    <visual name="link_1_shell"><origin xyz="0.015 0 0.05" rpy="0 0.291457 0"/><geometry><cylinder radius="0.05" length="0.104403"/></geometry></visual>
    <collision name="link_1_shell"><origin xyz="0.015 0 0.05" rpy="0 0.291457 0"/><geometry><cylinder radius="0.05" length="0.104403"/></geometry></collision>
  </link>

  <!-- joint_2_r: −143.5°/+43.5° -->
  <joint name="joint_2_r" type="revolute">
    <parent link="link_1_r"/>
    <child link="link_2_r"/>
    <origin xyz="0.03 0 0.1" rpy="1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.50455" upper="0.75922" velocity="3.1416" effort="20"/>
  </joint>

  <link name="link_2_r">
    <inertial><origin xyz="-0.015 0.086415 0" rpy="-1.570796 -0.171868 0.171868"/><mass value="0.9"/><inertia ixx="2.870e-03" ixy="0" ixz="0" iyy="2.870e-03" iyz="0" izz="1.125e-03"/></inertial>
    <visual name="link_2_shell"><origin xyz="-0.015 0.086415 0" rpy="-1.570796 -0.171868 0.171868"/><geometry><cylinder radius="0.05" length="0.175414"/></geometry></visual>
    <collision name="link_2_shell"><origin xyz="-0.015 0.086415 0" rpy="-1.570796 -0.171868 0.171868"/><geometry><cylinder radius="0.05" length="0.175414"/></geometry></collision>
  </link>

  <!-- joint_7_r: ±168.5° -->
  <joint name="joint_7_r" type="revolute">
    <parent link="link_2_r"/>
    <child link="link_3_r"/>
    <origin xyz="-0.03 0.17283 0" rpy="-1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94088" upper="2.94088" velocity="3.1416" effort="20"/>
  </joint>

  <link name="link_3_r">
    <inertial><origin xyz="-0.02094 0 0.039365" rpy="0 -0.488876 0"/><mass value="0.7"/><inertia ixx="8.183e-04" ixy="0" ixz="0" iyy="8.183e-04" iyz="0" izz="7.087e-04"/></inertial>
    <visual name="link_3_shell"><origin xyz="-0.02094 0 0.039365" rpy="0 -0.488876 0"/><geometry><cylinder radius="0.045" length="0.089176"/></geometry></visual>
    <collision name="link_3_shell"><origin xyz="-0.02094 0 0.039365" rpy="0 -0.488876 0"/><geometry><cylinder radius="0.045" length="0.089176"/></geometry></collision>
  </link>

  <!-- joint_3_r: −123.5°/+80° -->
  <joint name="joint_3_r" type="revolute">
    <parent link="link_3_r"/>
    <child link="link_4_r"/>
    <origin xyz="-0.04188 0 0.07873" rpy="1.5708 -1.5708 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.15548" upper="1.39626" velocity="3.1416" effort="20"/>
  </joint>

  <link name="link_4_r">
    <inertial><origin xyz="0.02025 0.082305 0" rpy="-1.570796 0.241244 -0.241244"/><mass value="0.6"/><inertia ixx="1.741e-03" ixy="0" ixz="0" iyy="1.741e-03" iyz="0" izz="6.075e-04"/></inertial>
    <visual name="link_4_shell"><origin xyz="0.02025 0.082305 0" rpy="-1.570796 0.241244 -0.241244"/><geometry><cylinder radius="0.045" length="0.169519"/></geometry></visual>
    <collision name="link_4_shell"><origin xyz="0.02025 0.082305 0" rpy="-1.570796 0.241244 -0.241244"/><geometry><cylinder radius="0.045" length="0.169519"/></geometry></collision>
  </link>

  <!-- joint_4_r: ±290° -->
  <joint name="joint_4_r" type="revolute">
    <parent link="link_4_r"/>
    <child link="link_5_r"/>
    <origin xyz="0.0405 0.16461 0" rpy="-1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-5.06145" upper="5.06145" velocity="6.9813" effort="20"/>
  </joint>

  <link name="link_5_r">
    <inertial><origin xyz="-0.0135 0 0.050195" rpy="0 -0.262734 0"/><mass value="0.5"/><inertia ixx="6.503e-04" ixy="0" ixz="0" iyy="6.503e-04" iyz="0" izz="4.000e-04"/></inertial>
    <visual name="link_5_shell"><origin xyz="-0.0135 0 0.050195" rpy="0 -0.262734 0"/><geometry><cylinder radius="0.04" length="0.103957"/></geometry></visual>
    <collision name="link_5_shell"><origin xyz="-0.0135 0 0.050195" rpy="0 -0.262734 0"/><geometry><cylinder radius="0.04" length="0.103957"/></geometry></collision>
  </link>

  <!-- joint_5_r: −88°/+138° -->
  <joint name="joint_5_r" type="revolute">
    <parent link="link_5_r"/>
    <child link="link_6_r"/>
    <origin xyz="-0.027 0 0.10039" rpy="1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.53589" upper="2.40855" velocity="6.9813" effort="20"/>
  </joint>

  <link name="link_6_r">
    <inertial><origin xyz="0.0135 0.0145 0" rpy="-1.570796 0.749699 -0.749699"/><mass value="0.3"/><inertia ixx="1.592e-04" ixy="0" ixz="0" iyy="1.592e-04" iyz="0" izz="2.400e-04"/></inertial>
    <visual name="link_6_shell"><origin xyz="0.0135 0.0145 0" rpy="-1.570796 0.749699 -0.749699"/><geometry><cylinder radius="0.04" length="0.039623"/></geometry></visual>
    <collision name="link_6_shell"><origin xyz="0.0135 0.0145 0" rpy="-1.570796 0.749699 -0.749699"/><geometry><cylinder radius="0.04" length="0.039623"/></geometry></collision>
  </link>

  <!-- joint_6_r: ±229° -->
  <joint name="joint_6_r" type="revolute">
    <parent link="link_6_r"/>
    <child link="link_7_r"/>
    <origin xyz="0.027 0.029 0" rpy="-1.5708 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.99680" upper="3.99680" velocity="6.9813" effort="20"/>
  </joint>

  <link name="link_7_r">
    <inertial><origin xyz="0 0 -0.0065" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="3.670e-05" ixy="0" ixz="0" iyy="3.670e-05" iyz="0" izz="6.125e-05"/></inertial>
    <visual name="link_7_shell"><origin xyz="0 0 -0.0065" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.027"/></geometry></visual>
    <collision name="link_7_shell"><origin xyz="0 0 -0.0065" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.027"/></geometry></collision>
  </link>

  <joint name="flange_r" type="fixed">
    <parent link="link_7_r"/>
    <child link="gripper_r_base"/>
    <origin xyz="0 0 0.007" rpy="0 0 3.141592653589793"/>
  </joint>

  <!-- The flange frame (named as in the public description); the ring tool mounts here. -->
  <link name="gripper_r_base"/>

  <joint name="ring_tool_mount" type="fixed">
    <parent link="gripper_r_base"/>
    <child link="ring_tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Botany-Bot ring inspection tool (our design; mass ~0.08 kg, aluminium). -->
  <link name="ring_tool">
    <inertial><origin xyz="0 0 0.09" rpy="0 0 0"/><mass value="0.08"/><inertia ixx="1.641e-04" ixy="0" ixz="0" iyy="1.641e-04" iyz="0" izz="1.600e-05"/></inertial>
    <!-- Handle: rod radius 0.006 m along flange z from the flange, 0.12 m long,
         ending at the outer edge of the ring. -->
    <visual name="handle"><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.006" length="0.12"/></geometry></visual>
    <collision name="handle"><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><cylinder radius="0.006" length="0.12"/></geometry></collision>
    <!-- Ring: inner radius 0.025 m, tube radius 0.004 m, centre at z = 0.153 m, in the
         flange x-z plane (normal = flange y). 12 straight tube segments whose ends lie
         on the tube centre-line circle (radius 0.029 m). -->
    <visual name="ring_00"><origin xyz="0.027057 0 0.16025" rpy="0 -0.261799 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_00"><origin xyz="0.027057 0 0.16025" rpy="0 -0.261799 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_01"><origin xyz="0.019807 0 0.172807" rpy="0 -0.785398 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_01"><origin xyz="0.019807 0 0.172807" rpy="0 -0.785398 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_02"><origin xyz="0.00725 0 0.180057" rpy="0 -1.308997 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_02"><origin xyz="0.00725 0 0.180057" rpy="0 -1.308997 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_03"><origin xyz="-0.00725 0 0.180057" rpy="0 -1.832596 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_03"><origin xyz="-0.00725 0 0.180057" rpy="0 -1.832596 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_04"><origin xyz="-0.019807 0 0.172807" rpy="0 -2.356194 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_04"><origin xyz="-0.019807 0 0.172807" rpy="0 -2.356194 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_05"><origin xyz="-0.027057 0 0.16025" rpy="0 -2.879793 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_05"><origin xyz="-0.027057 0 0.16025" rpy="0 -2.879793 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_06"><origin xyz="-0.027057 0 0.14575" rpy="0 2.879793 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_06"><origin xyz="-0.027057 0 0.14575" rpy="0 2.879793 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_07"><origin xyz="-0.019807 0 0.133193" rpy="0 2.356194 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_07"><origin xyz="-0.019807 0 0.133193" rpy="0 2.356194 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_08"><origin xyz="-0.00725 0 0.125943" rpy="0 1.832596 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_08"><origin xyz="-0.00725 0 0.125943" rpy="0 1.832596 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_09"><origin xyz="0.00725 0 0.125943" rpy="0 1.308997 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_09"><origin xyz="0.00725 0 0.125943" rpy="0 1.308997 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_10"><origin xyz="0.019807 0 0.133193" rpy="0 0.785398 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_10"><origin xyz="0.019807 0 0.133193" rpy="0 0.785398 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
    <visual name="ring_11"><origin xyz="0.027057 0 0.14575" rpy="0 0.261799 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></visual>
    <collision name="ring_11"><origin xyz="0.027057 0 0.14575" rpy="0 0.261799 0"/><geometry><cylinder radius="0.004" length="0.015012"/></geometry></collision>
  </link>

  <!-- Tool centre point: the ring's centre.  x along the handle away from the flange (= flange z),
       y = flange x, z = the ring's normal (= flange y).  Right-handed. -->
  <joint name="tcp_r_joint" type="fixed">
    <parent link="ring_tool"/>
    <child link="tcp_r"/>
    <origin xyz="0 0 0.153" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
  </joint>

  <link name="tcp_r"/>

</robot>
