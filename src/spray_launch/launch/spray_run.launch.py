"""`ros2 launch spray_launch spray_run.launch.py [mode:=lockstep|realtime] [method:=...] [backend:=...]
[record:=true|false] [graph:=spray_run] [overrides:="KEY=VALUE ..."]`: the spray graph of spray_run.yaml with
stock ROS 2 launch (spray_launch/ros_launch.py builds it from the graph file, as the project's launcher does)."""

from spray_launch.ros_launch import generate_launch_description

__all__ = ["generate_launch_description"]
