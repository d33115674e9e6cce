# Every parameter of the simulator node, the one place of their values (declared with unit, range and description
# from spray_sim/config.py: SimulatorConfig; tests/unit/test_config_files.py checks this file against it).
# Run: ros2 run spray_sim simulator --ros-args --params-file config/sim.yaml
simulator:
  ros__parameters:
    mode: lockstep                 # lockstep (publishes /clock, waits for the acks) | realtime (wall clock)
    scenario_file: ""              # "" = config/default_scenario.yaml of this package
    seed: 0                        # of the scenario, jolts and noise
    num_leaves: 0                  # 0 = the scenario's row.num_leaves
    robot_geometry: ""             # robot file of the arms ("": the scenario's; robot_two_arms.yaml: two arms)
    max_sim_time: 0.0              # s, 0 = until the platform passed the last leaf
    end_margin: 0.3                # m past the last leaf
    lockstep_ack_topics: ["arm/joint_velocity_cmd"]   # relative: every arm's; [""] = free-run
    lockstep_scene_ack_topics: [""]   # e.g. ["/perception/crops"]: wait for the scene localizer's answer too
    lockstep_timeout: 1.0          # wall s per frame
    startup_wait_for_recorder: false   # the launcher sets it when it records: the bag then holds the first frame
    recorder_node: "spray_bag_recorder"   # the node startup_wait_for_recorder waits for
    lockstep_wait_for_recorder: false  # the launcher sets it when it records: each frame waits for the bag too
    recorder_progress_topic: "/recorder/progress"   # the recorder's TimeReference: the bag holds the run up to it
    startup_wait_for_topics: [""]      # lockstep: topics to see with a publisher and a subscriber before the first frame
    startup_wait_for_nodes: [""]       # lockstep: nodes to see subscribed before the first frame (the launcher: the evaluator)
    startup_timeout: 10.0          # wall s to wait for ack publishers / image subscribers
    physics_dt: 0.002              # s, arm integration step (split at command effective times)
    joint_state_rate: 125.0        # Hz (>= 100)
    truth_rate: 30.0               # Hz
    command_latency: 0.010         # s after the frame period (docs/DESIGN.md latency model)
    command_timeout: 0.05          # s of sim time without a command -> arm stops (the arm's own watchdog)
    nozzle_timeout: 0.05           # s of sim time without a nozzle command -> the open nozzle closes (deadman)
    stale_command_age: 0.0666667   # s: a command sent (realtime; arriving, lockstep) later than this after its frame counts as stale (unless braking)
    refuse_stale_commands: true    # the arm's controller refuses such a stale command and brakes instead (false: it acts, counted)
    future_stamp_tolerance: 0.01   # realtime: s a command stamp may lie ahead of the wall clock
    stall_threshold: 0.0333333     # realtime: s behind the wall clock that count as a stall of the simulator
    motor_time_constant: 0.03      # s
    encoder_noise: 0.0005          # rad
    pixel_noise: true              # Gaussian, sigma from the scenario
    motion_blur: true              # along the camera motion during the exposure
    publish_scene_camera: true     # false: the scene camera is not even rendered
    hand_encoding: rgb8            # rgb8 | bayer_rggb8 (a third of the bytes to send; the extractor demosaics)
    opencv_threads: 2              # cv2 threads for rendering (2 measured faster than 1 in lockstep)
    status_period: 1.0             # wall s
