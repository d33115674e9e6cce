"""spray_launch: the launcher and supervisor of the spray graph (there is no `ros2 launch` here).

`graph` parses and validates graph files and builds command lines and params files; `supervisor` runs the
processes through the exec wrapper `child` (death signal, priority); all plain Python. The arm is stopped by
the graph's arm guard (`spray_arm_driver.arm_guard`), which the supervisor triggers; `container` runs several
nodes in one process; `cli` is the `launch` console script.
"""
