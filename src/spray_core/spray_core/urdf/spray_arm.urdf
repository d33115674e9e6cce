<?xml version="1.0"?>
<!--
  Spray arm: a stand-in for the ZUTO460-BRG 4-axis desktop arm of Zhao et al. (2020).

  Kinematics (all lengths in m, angles in rad, REP-103: x forward = robot travel direction, y left, z up):
    waist       q1  revolute about z      range (-1.7, 0.5)   paper, section "Effect of adding joint limit constraints"
    shoulder    q2  revolute about y      range (-2.0, -0.2)  paper; q2 < 0 raises the upper arm above horizontal
    elbow       q3  revolute about y      range ( 0.9, 2.0)   paper; q3 > 0 folds the forearm down
    wrist_pitch     PASSIVE, about y      always -(q2+q3)     the parallelogram that keeps the flange level
    wrist_roll  q4  revolute about z      range (-pi, pi)     +-pi as in docs/DESIGN.md

  The URDF <mimic> tag can only follow ONE leader joint, so "wrist_pitch = -(shoulder + elbow)" cannot be written
  here; spray_core.arm_model sets it in code, and anyone publishing joint states (robot_state_publisher) must
  publish wrist_pitch = -(q2 + q3) too.

  Geometry (chosen for ~460 mm reach = upper arm + forearm + wrist offset = 0.22 + 0.22 + 0.02 m):
    arm_base_link origin: centre of the mounting face on the platform, on the waist axis. The mounting face is
                          ARM_MOUNT_HEIGHT = 0.38 m above ground on the level platform (arm_model.py).
    shoulder axis:        0.10 m above the mounting face (0.04 m base housing + 0.06 m waist turret).
    upper arm:            0.22 m shoulder axis -> elbow axis.
    forearm:              0.22 m elbow axis -> wrist pitch axis.
    wrist:                roll axis 0.02 m forward of and 0.04 m below the wrist pitch axis.
    tool flange:          0.02 m below the roll joint (face of the roll servo horn).
    nozzle tip:           0.175 m below the flange (spray lance), on the roll axis.
    eye-in-hand camera:   0.035 m forward (+x of the flange) of the nozzle, optical centre level with the nozzle
                          tip, optical axis straight down.
  So the nozzle tip is 0.04 + 0.02 + 0.175 = 0.235 m below and 0.02 m forward of the wrist pitch axis; with the
  upper arm and forearm both horizontal (not reachable within the limits) it would be at (0.46, 0, -0.135).

  Masses: estimates for a desktop arm of this class with aluminium links and small stepper/servo drives (total
  moving mass ~1.0 kg, tool 0.10 kg); inertias are those of the boxes/cylinders given next to each link, about the
  centre of mass. They only matter for dynamics/effort estimates, not for the kinematics the controller uses.

  Limits: velocity limits are arm_model.QD_MAX (engineering estimates for a stepper-driven desktop arm carrying
  ~0.1 kg, not datasheet values); efforts are the rated continuous torques at the joint after the gearbox needed
  to hold the outstretched arm plus tool with a ~2x margin:
    shoulder: 0.10 kg tool at 0.46 m + 0.53 kg of arm at ~0.2 m -> ~1.5 N m static -> 4 N m
    elbow:    0.10 kg at 0.24 m + 0.29 kg at ~0.12 m              -> ~0.6 N m static -> 2 N m
    waist:    no gravity load, accelerates the arm (~0.01 kg m^2 at 6 rad/s^2)        -> 2 N m
    wrist_roll: tool only                                                              -> 0.5 N m
    wrist_pitch: passive; the parallelogram rods carry it (value only informative)     -> 2 N m
-->
<robot name="spray_arm">

  <!-- Base housing with the waist motor: cylinder r 0.06, h 0.04, 0.60 kg. -->
  <link name="arm_base_link">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="0.60"/>
      <inertia ixx="6.2e-4" ixy="0" ixz="0" iyy="6.2e-4" iyz="0" izz="1.08e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04"/></geometry>
    </visual>
  </link>

  <!-- Waist: yaw about z at the top of the base housing (0.04 m). q1 in (-1.7, 0.5) rad; -1.7 turns the arm to
       the right (y negative). Velocity 2.0 rad/s (QD_MAX[0]), effort 2 N m. -->
  <joint name="waist" type="revolute">
    <parent link="arm_base_link"/>
    <child link="waist_link"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7" upper="0.5" velocity="2.0" effort="2.0"/>
  </joint>

  <!-- Waist turret carrying the shoulder and elbow drives: box 0.08 x 0.08 x 0.06, 0.40 kg. -->
  <link name="waist_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.40"/>
      <inertia ixx="3.33e-4" ixy="0" ixz="0" iyy="3.33e-4" iyz="0" izz="4.27e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.06"/></geometry>
    </visual>
  </link>

  <!-- Shoulder: pitch about y, 0.06 m above the waist joint (0.10 m above arm_base_link). q2 in (-2.0, -0.2) rad:
       a rotation about +y by a negative angle tilts the upper arm (+x) upward. Velocity 2.5 rad/s, effort 4 N m. -->
  <joint name="shoulder" type="revolute">
    <parent link="waist_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="-0.2" velocity="2.5" effort="4.0"/>
  </joint>

  <!-- Upper arm: 0.22 m along its x axis; box 0.22 x 0.03 x 0.04, 0.25 kg. -->
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="5.2e-5" ixy="0" ixz="0" iyy="1.042e-3" iyz="0" izz="1.027e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <geometry><box size="0.22 0.03 0.04"/></geometry>
    </visual>
  </link>

  <!-- Elbow: pitch about y at the end of the upper arm (0.22 m). q3 in (0.9, 2.0) rad, positive folds the forearm
       down. Velocity 2.5 rad/s, effort 2 N m. -->
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.22 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.9" upper="2.0" velocity="2.5" effort="2.0"/>
  </joint>

  <!-- Forearm: 0.22 m along its x axis; box 0.22 x 0.025 x 0.03, 0.18 kg. -->
  <link name="forearm_link">
    <inertial>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <mass value="0.18"/>
      <inertia ixx="2.3e-5" ixy="0" ixz="0" iyy="7.40e-4" iyz="0" izz="7.35e-4"/>
    </inertial>
    <visual>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <geometry><box size="0.22 0.025 0.03"/></geometry>
    </visual>
  </link>

  <!-- PASSIVE wrist pitch at the end of the forearm (0.22 m): always -(q2 + q3), set by arm_model.py, so the
       wrist stays level. Its range follows from those of q2 and q3: q2 + q3 in (-1.1, 1.8) -> (-1.8, 1.1).
       Velocity |q2'| + |q3'| <= 5.0 rad/s. -->
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_link"/>
    <origin xyz="0.22 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.1" velocity="5.0" effort="2.0"/>
  </joint>

  <!-- Level wrist bracket holding the roll servo: box 0.04 x 0.03 x 0.05, 0.06 kg. -->
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.01 0 -0.02" rpy="0 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="1.7e-5" ixy="0" ixz="0" iyy="2.05e-5" iyz="0" izz="1.25e-5"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0 -0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.03 0.05"/></geometry>
    </visual>
  </link>

  <!-- Wrist roll: yaw about the (always vertical) z axis, 0.02 m forward of and 0.04 m below the wrist pitch axis.
       q4 in (-pi, pi). Velocity 3.0 rad/s, effort 0.5 N m. -->
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0.02 0 -0.04" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265358979" upper="3.14159265358979" velocity="3.0" effort="0.5"/>
  </joint>

  <!-- Roll servo horn: cylinder r 0.02, h 0.02, 0.05 kg. -->
  <link name="wrist_roll_link">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="6.7e-6" ixy="0" ixz="0" iyy="6.7e-6" iyz="0" izz="1.0e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.02"/></geometry>
    </visual>
  </link>

  <!-- Tool flange: the horn's face, 0.02 m below the roll joint; axes parallel to the wrist (z up, x along the arm
       when q4 = 0). -->
  <joint name="tool_flange_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="tool_flange"/>
    <origin xyz="0 0 -0.02" rpy="0 0 0"/>
  </joint>

  <!-- Tool = spray lance (0.04 kg) + nozzle (0.02 kg) + camera board and bracket (0.04 kg): 0.10 kg, box
       0.05 x 0.03 x 0.175 centred 0.015 m forward and 0.09 m below the flange. -->
  <link name="tool_flange">
    <inertial>
      <origin xyz="0.015 0 -0.09" rpy="0 0 0"/>
      <mass value="0.10"/>
      <inertia ixx="2.63e-4" ixy="0" ixz="0" iyy="2.76e-4" iyz="0" izz="2.8e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.005" length="0.175"/></geometry>
    </visual>
  </link>

  <!-- Nozzle tip: 0.175 m below the flange on the roll axis. Rotated by pi about x so its z axis points DOWN
       along the spray; its x axis stays the flange x axis (tool yaw = q1 + q4 is the heading of this x axis). -->
  <joint name="nozzle_joint" type="fixed">
    <parent link="tool_flange"/>
    <child link="nozzle_link"/>
    <origin xyz="0 0 -0.175" rpy="3.14159265358979 0 0"/>
  </joint>
  <link name="nozzle_link"/>

  <!-- Eye-in-hand camera (OV7725 board): optical centre 0.011 m behind (-x of the flange) and 0.018 m right (-y)
       of the nozzle tip (21 mm in all) and level with it, so the camera depth to a leaf equals the nozzle height
       above it. In the image the nozzle's line then falls up-left of the centre: at the spray height Z = 2.8 d
       the leaf under the nozzle is imaged at about (cx - f*0.018/Z, cy - f*0.011/Z), which for f = 566 px and
       d = 45 mm is (238, 190) px: the paper's s* = (237, 189), and the whole leaf stays in the 640x480 view.
       REP-103 body frame: x along the optical axis = straight down, y = flange +y, z = flange +x. -->
  <joint name="hand_camera_joint" type="fixed">
    <parent link="tool_flange"/>
    <child link="hand_camera_link"/>
    <origin xyz="-0.011 -0.018 -0.175" rpy="0 1.5707963267949 0"/>
  </joint>
  <link name="hand_camera_link">
    <visual>
      <origin xyz="-0.01 0 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.03 0.03"/></geometry>
    </visual>
  </link>

  <!-- REP-103 optical frame: z forward (straight down), x right, y down in the image. Standard body -> optical
       rotation rpy (-pi/2, 0, -pi/2). At q4 = 0 its x axis is flange -y and its y axis is flange -x. -->
  <joint name="hand_camera_optical_joint" type="fixed">
    <parent link="hand_camera_link"/>
    <child link="hand_camera_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267949 0 -1.5707963267949"/>
  </joint>
  <link name="hand_camera_optical"/>

</robot>
