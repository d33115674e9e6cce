# Every parameter of the evaluator node, the one place of their values (declared with unit, range and description
# from spray_eval/config.py: EvaluatorConfig; tests/unit/test_config_files.py checks this file against it).
# Run: ros2_ws/install/spray_eval/lib/spray_eval/spray_evaluator --ros-args --params-file config/evaluator.yaml
# The graph file (spray_launch/config/spray_run.yaml) sets output_dir to the run directory.
evaluator:
  ros__parameters:
    output_dir: "."              # results.json goes here
    spray_duration: 0.5          # s, the planner's spray time per leaf (effective: open >= 90 % of it)
    features_max_age: 0.1        # s: the nozzle may be open only while the latest features are this fresh
    nozzle_reaction: 0.1         # s the planner may take to close the nozzle after the features went bad
    nozzle_latency: 0.043333     # s: a nozzle decision answering the frame stamped t acts at t + this (1/30 + 0.010)
    robot_geometry: ""           # robot file: each of its arms judged on its own truth, results merged ("": one arm)
