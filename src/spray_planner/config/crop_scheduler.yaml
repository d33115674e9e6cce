# The crop scheduler node's own parameters, the one place of their values (declared with unit, range and
# description from spray_planner/config.py: CropSchedulerConfig; tests/unit/test_crop_scheduler.py checks this file
# against it). The rule: spray_planner/crop_scheduler.py. What it reckons of the arms' moves (spray_duration,
# min_window_time, arm_accel, arm_speed, joint_margin, default_diameter, taught_s_star_file) the graph has follow
# the planner's parameters (spray_launch/config/spray_run.yaml, `follow`); run alone it takes their defaults,
# which are the planner's.
crop_scheduler:
  ros__parameters:
    settle: 0.1  # an arm converges this long on a crop once there, before its spray, s (PLANNER_DECISIONS §9.21)
    min_speed: 0.02  # below this platform speed no assignment is made or changed, m/s
    forget_after: 3.0  # a crop not seen for this long and past every arm's stretch is forgotten, s
    velocity_timeout: 0.5  # crops stamped this long after the last platform velocity get no decision, s
    robot_geometry: ""  # robot file with the arms (`arms:`); "": spray_core's robot.yaml (one arm: refused). The two-arm graph passes spray_core's robot_two_arms.yaml
