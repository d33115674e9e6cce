<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spray_bag</name>
  <version>0.1.0</version>
  <description>rosbag2-compatible MCAP recorder, player, info and recover tools (the project's rosbag2 stand-in).</description>
  <maintainer email="maintainers@spray-arm.dev">Spray arm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>spray_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
