cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# ROS 2 Jazzy's tf2_msgs (ros2/geometry2, branch jazzy), built here because it is not on PyPI: the same package
# name and definitions, so the type names and RIHS01 type hashes are stock ROS's (tests/unit/test_tf2_msgs.py).
# The action LookupTransform is left out: nothing here uses it.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
