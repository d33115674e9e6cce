<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spray_launch</name>
  <version>0.1.0</version>
  <description>Launcher and supervisor of the spray graph: one YAML file, per-node logs, arm stop on a node's death, clean shutdown.</description>
  <maintainer email="maintainers@spray-arm.dev">Spray arm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>spray_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>spray_arm_driver</exec_depend>
  <!-- the stock bring-up (launch/spray_run.launch.py) and its recording: ros2 bag record -s mcap -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2bag</exec_depend>
  <exec_depend>rosbag2_storage_mcap</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
