<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spray_live_view</name>
  <version>0.1.0</version>
  <description>The live view: the running spray graph served over the Foxglove WebSocket protocol (cameras as JPEG, joints, features, plan, task state, markers, tf, image overlays), read-only, and a Foxglove layout for it.</description>
  <maintainer email="maintainers@spray-arm.dev">Spray arm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>spray_core</exec_depend>
  <exec_depend>spray_interfaces</exec_depend>
  <exec_depend>spray_bag</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <!-- foxglove-sdk (PyPI, the Python module `foxglove`): no system package; rosdep installs it with pip -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
