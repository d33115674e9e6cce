# The teach-in graph (issue 17 item 4; spray_planner/teach.py): the simulator standing over one leaf
# (teach_scenario.yaml), the moment extractor and the velocity driver, and NO planner: the teleop in a terminal of
# its own is the only source of twists, the driver still the only path to the arm.
#   scripts/run.sh python scripts/launch.py teach                      # this graph (realtime: a human jogs)
#   scripts/run.sh ros2_ws/install/spray_planner/lib/spray_planner/spray_teach_teleop --ros-args \
#       --params-file src/spray_planner/config/teach.yaml -p height_source:=truth -p output_file:=taught.yaml
#                                                                      # second terminal: the keys ('?' lists them)
#   scripts/run.sh python scripts/launch.py --set planner.taught_s_star_file=$PWD/taught.yaml   # spray with it
# On a busy machine (the simulator reports stalls, the driver LATE twists): --set mode=lockstep.
# On the robot the same graph less the simulator: the robot's camera driver and the driver's hardware backend.
settings:
  mode: realtime                # realtime (the wall clock: a human jogs) | lockstep
  method: potential_field       # unused (no planner); the launcher's graph keys
  domain_id: null
  log_dir: out/runs
  record: false
  shutdown_timeout: 5.0
  compose: true
  container_executor: events
  stop_arm: on_failure
  stop_arm_duration: 1.0
  arm_guard: arm_guard
  live_view: false

nodes:
  - name: arm_guard
    package: spray_arm_driver
    executable: arm_guard
    required: false
    priority: {nice: -10}
    args: ["--duration", "${stop_arm_duration}"]

  - name: state_publisher
    package: spray_description
    executable: state_publisher
    params_files: [pkg://spray_description/config/state_publisher.yaml]
    required: false

  - name: simulator
    package: spray_sim
    executable: simulator
    priority: {nice: -10}
    params_files: [pkg://spray_sim/config/sim.yaml]
    parameters:
      mode: ${mode}
      use_sim_time: false
      scenario_file: ${graph_dir}/teach_scenario.yaml
      publish_scene_camera: false   # no scene localizer: the leaf stands still under the arm
      # lockstep: start when the teleop is there (its twists answer the frames through the driver)
      startup_wait_for_topics: ["/perception/features", "/servo/twist_cmd"]
      startup_timeout: 60.0
    exit_ends_run: true

  - name: velocity_driver
    package: spray_arm_driver
    executable: velocity_driver
    priority: {nice: -10}
    component: spray_arm_driver.driver_node:VelocityDriverNode
    container: control
    params_files: [pkg://spray_arm_driver/config/driver.yaml]

  - name: moment_extractor
    package: spray_perception
    executable: moment_extractor
    component: spray_perception.moment_extractor_node:MomentExtractorNode
    container: control
    params_files: [pkg://spray_perception/config/perception.yaml]

  - name: live_view
    package: spray_live_view
    executable: live_view
    enabled: ${live_view}
    required: false
    params_files: [pkg://spray_live_view/config/live_view.yaml]
