# Every parameter of the crop scheduler node, the one place of their values (declared with unit, range and
# description from spray_planner/config.py: CropSchedulerConfig; spray_planner/test/test_crop_scheduler.py checks
# this file against it). The rule: spray_planner/crop_scheduler.py.
crop_scheduler:
  ros__parameters:
    spray_duration: 0.5  # nozzle open time per crop, s (the planner's)
    settle: 0.2  # an arm converges this long on a crop once there, before its spray, s (the planner: 0.24-0.28 s)
    min_window_time: 1.2  # an arm is given a crop only if free this long before it leaves its stretch, and falls behind when still not on it then, s (the planner's)
    arm_accel: 1.2  # an arm's acceleration along the row between two crops, m/s² (the planner's rendezvous_accel)
    arm_speed: 0.6  # an arm's speed bound along the row, m/s (the planner's preposition_speed)
    min_speed: 0.02  # below this platform speed no assignment is made or changed, m/s
    forget_after: 3.0  # a crop not seen for this long and past every arm's stretch is forgotten, s
    joint_margin: 0.05  # reachable stretch: every joint this far inside its range, rad (the planner's)
    default_diameter: 0.045  # leaf diameter when the scene camera gives none, m (the planner's)
    velocity_timeout: 0.5  # crops stamped this long after the last platform velocity get no decision, s
    robot_geometry: ""  # robot file with the arms (`arms:`); "": spray_core's robot.yaml (one arm: refused). The two-arm graph passes spray_core's robot_two_arms.yaml
    taught_s_star_file: ""  # taught s* YAML whose spray height the stretches use ("": the computed s*, 2.8 d)
