# Every parameter of the robot state publisher (spray_description/config.py: StatePublisherConfig; checked against
# it by tests/unit/test_robot_description.py).
state_publisher:
  ros__parameters:
    urdf_file: ""        # the arm's URDF ("" = spray_core/urdf/spray_arm.urdf)
    robot_geometry: ""   # robot.yaml with the arm and scene camera mounts ("" = spray_core's, as every node)
