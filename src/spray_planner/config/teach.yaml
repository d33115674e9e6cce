# Every parameter of the teach-in teleop (spray_teach_teleop), the one place of their values (declared with unit,
# range and description from spray_planner/config.py: TeachConfig). Run (beside spray_launch's teach.yaml graph):
#   ros2 run spray_planner spray_teach_teleop --ros-args --params-file config/teach.yaml -p output_file:=taught.yaml
#   (here: scripts/run.sh ros2_ws/install/spray_planner/lib/spray_planner/spray_teach_teleop --ros-args ...)
teach_teleop:
  ros__parameters:
    output_file: "taught_s_star.yaml"  # where the taught s* is written (YAML); the planner's taught_s_star_file
    speed: 0.02  # jog speed at the start, m/s
    speed_step: 1.25  # factor of one speed up (q) / down (z) key
    max_speed: 0.1  # jog speed bound, m/s
    record_frames: 5  # frames of the leaf at rest averaged into the taught s*
    height_source: "typed"  # the nozzle height above the leaf: typed (h <m> or r <m>) or truth (the simulator's)
    settle_time: 0.3  # s after a record key before frames are taken (the arm comes to rest)
    record_timeout: 3.0  # s: a record without its frames by then fails
    max_features_age: 0.0666667  # s: features older than this against the newest hand frame are not recorded
    input: "auto"  # keys from: auto (a terminal if stdin is one), terminal (key presses) or lines (a pipe)
