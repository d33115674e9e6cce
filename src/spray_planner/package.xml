<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spray_planner</name>
  <version>0.1.0</version>
  <description>Improved potential-field planner with image-based visual servoing, the image-moment baseline, and the spray task.</description>
  <maintainer email="maintainers@spray-arm.dev">Spray arm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>spray_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-daqp-pip</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>spray_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
