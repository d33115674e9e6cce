<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spray_description</name>
  <version>0.1.0</version>
  <description>The robot's description on the graph: the robot state publisher (/robot_description, /tf_static, /tf from /joint_states).</description>
  <maintainer email="maintainers@spray-arm.dev">Spray arm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>spray_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
