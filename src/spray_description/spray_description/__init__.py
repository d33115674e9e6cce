"""The robot's description on the graph: /robot_description, /tf_static and /tf of the arm's joints."""
