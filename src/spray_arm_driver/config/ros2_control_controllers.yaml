# ros2_control controllers for the velocity driver's `backend: ros2_control` (a real arm behind a ros2_control
# hardware interface). Not read by any node of this stack: it is the controller manager's parameters file.
#
#   ros2 run controller_manager ros2_control_node --ros-args --params-file ros2_control_controllers.yaml \
#       (with the robot description of your hardware: its <ros2_control> tag names the four joints below, each with
#        a `velocity` command interface and `position` + `velocity` state interfaces)
#   ros2 run controller_manager spawner joint_state_broadcaster velocity_controller
#   velocity_driver --ros-args --params-file driver.yaml -p backend:=ros2_control
#
# The driver's defaults (config/driver.yaml: ros2_control.command_topic = /velocity_controller/commands,
# ros2_control.joints = the list below) match this file; tests/unit/test_ros2_control_backend.py checks it. If your
# controller holds more joints or another order, give the driver the controller's `joints` list as it is.
#
# Behaviour to know (forward_command_controller, the base of JointGroupVelocityController): it writes the last
# command it received at every update and has no timeout, so the arm keeps the last velocity until the next
# command. The driver keeps publishing at its control_rate (100 Hz) and decelerates to zero on its own watchdog;
# a driver that dies leaves the last command standing unless the hardware interface has a command timeout.
controller_manager:
  ros__parameters:
    update_rate: 125                # Hz: the read/update/write loop; /joint_states at this rate (driver: >= 100 Hz)

    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster

    velocity_controller:
      type: velocity_controllers/JointGroupVelocityController

# /joint_states (sensor_msgs/JointState): every joint of the hardware in its order, position, velocity and effort
# (NaN for an interface a joint does not have); the driver reads its four joints by name.
joint_state_broadcaster:
  ros__parameters: {}

# Subscribes /velocity_controller/commands (std_msgs/Float64MultiArray, one velocity in rad/s per joint in this
# order); the command interface is `velocity` (JointGroupVelocityController sets interface_name itself).
velocity_controller:
  ros__parameters:
    joints:
      - waist
      - shoulder
      - elbow
      - wrist_roll
