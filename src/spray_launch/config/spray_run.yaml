# The whole spray graph (launcher: scripts/launch.py or `ros2_ws/install/spray_launch/lib/spray_launch/launch`).
#   scripts/run.sh python scripts/launch.py                        # this file
#   scripts/run.sh python scripts/launch.py --set method=baseline --set mode=realtime --set record=false
#   scripts/run.sh python scripts/launch.py --set simulator.parameters.seed=3 --set simulator.parameters.num_leaves=4
#   scripts/run.sh python scripts/launch.py --set planner.servo_gain=12  # <node>.<parameter>: short for .parameters.
# Keys and substitutions: spray_launch/graph.py. use_sim_time is true in lockstep for every node that does not
# set it (the simulator keeps its wall clock: it is the one publishing /clock).
settings:
  mode: lockstep                # lockstep | realtime
  method: potential_field       # potential_field | baseline (the planner's `method` parameter)
  domain_id: null               # null: the launcher's ROS_DOMAIN_ID (0 when unset)
  log_dir: out/runs             # one run directory per run: logs/, params/, bag/
  record: true
  record_options:
    args: ["--all"]             # spray_bag record options after the output path (--topics ..., -e REGEX, ...)
    # camera images as image_transport's <topic>/compressed: JPEG 90 makes the demo bag 0.25 GB instead of 2.6 GB
    # (PNG, lossless, only 0.64 of raw on these noisy frames); `spray_bag play --decompress-images` replays them
    # as raw images. [--image-format, raw] records them raw, [--image-format, png] lossless.
    images: ["--image-format", "jpeg", "--jpeg-quality", "90"]
  shutdown_timeout: 5.0
  compose: true                 # the control chain in one process (container `control`); false: a process each
  container_executor: events    # rclpy's EventsExecutor in the container (single_threaded: its default one)
  stop_arm: on_failure          # on_failure | always | never: when the arm guard stops the arm
  stop_arm_duration: 1.0        # s of zero commands and nozzle=false after a trigger
  arm_guard: arm_guard          # the node below; the launcher triggers it (SIGUSR1) the moment a required node dies
  live_view: false              # true: the live view (Foxglove WebSocket on 127.0.0.1:8765, read-only)
  arm_backend: sim              # the driver's backend; serial: through the arm controller in the loop (serial_device)
  # the robot file: '' is spray_core's robot.yaml (one arm, every topic in the root namespace); robot_two_arms.yaml
  # carries two: the nodes marked per_arm run once per arm in its namespace (/arm_front/planner, ...), the crop
  # scheduler shares the crops out between them
  robot_geometry: ""
  local_arms: null              # the arms whose chains this computer runs (null: all); a computer per arm: [arm_rear]
  # DDS discovery: LOCALHOST keeps the graph on this computer (nothing outside it can reach the arm's topics); a
  # robot of several computers: SUBNET with the others' addresses in static_peers (docs/MULTI_HOST.md)
  discovery_range: LOCALHOST
  static_peers: []

nodes:
  # Stops the arm (zero joint velocities, nozzle closed) when the launcher sees a required node die: started first,
  # so its publishers are matched long before any death; it publishes nothing until then (spray_arm_driver's
  # arm_guard.py). Its death signal is SIGUSR1: a launcher killed by kill -9 gets the arm stopped too.
  - name: arm_guard
    package: spray_arm_driver
    executable: arm_guard
    required: false             # losing it is reported (a death could then not stop the arm), the run goes on
    priority: {nice: -10}       # the stop must not wait for a busy machine
    # also the zero command of the ros2_control controller (arm_backend ros2_control: it holds the last command,
    # with no timeout of its own): the same topic and joints as driver.yaml's ros2_control block (a test checks)
    args: ["--duration", "${stop_arm_duration}", "--ros2-control-topic", "/velocity_controller/commands",
           "--ros2-control-joints", "waist,shoulder,elbow,wrist_roll",
           "--arm-namespaces", "${arm_namespaces}"]   # several arms: it stops every arm this launcher runs

  # Early, so the bag holds the whole run; stopped together with the rest (after the arm stop when a node died).
  - name: recorder
    package: spray_bag
    executable: record
    enabled: ${record}
    required: false             # losing the recording is reported, the run goes on
    pass_ros_args: false        # spray_bag's record CLI takes rosbag2-style options, no --ros-args
    # after the SIGINT it drains the subscriptions and writes what it still holds (its queue keeps at most 1 s:
    # what a crash can lose): give it the time rather than SIGTERM it at 5 s (a SIGTERM, or a second stop
    # request, drops the backlog and closes a valid, shorter bag)
    shutdown_timeout: 30.0
    # lz4: zstd compresses the noisy camera frames by 14 % only, at 3x the CPU (211 against 638 MB/s here), and
    # the recorder shares 2 cores with the graph
    args: ["-o", "${run_dir}/bag", "--compression", "lz4", "--progress-topic", "/recorder/progress",
           "${record_options.images}", "${record_options.args}"]
    outputs: {bag: "${run_dir}/bag"}

  # Judges the run from the simulator's truth; writes ${run_dir}/results.json when the simulator reports
  # `finished` and again when stopped. The simulator (exit_ends_run) has exited before the launcher stops the
  # rest, so the evaluator has received everything the simulator published. Started before the
  # simulator so it sees the whole run.
  - name: evaluator
    package: spray_eval
    executable: spray_evaluator
    params_files: [pkg://spray_eval/config/evaluator.yaml]
    required: false             # losing the evaluation is reported, the run goes on
    parameters:
      output_dir: ${run_dir}
      robot_geometry: ${robot_geometry}   # several arms: each judged on its own truth, the results merged
    outputs: {results: "${run_dir}/results.json"}

  # The robot's description for viewers and the bag (spray_description): /robot_description, /tf_static and the
  # arm's joints on /tf from /joint_states (odom -> base_link on /tf is the simulator's, the odometry source).
  # Before the simulator, so the static transforms and the description are there from its first frame.
  - name: state_publisher
    package: spray_description
    executable: state_publisher
    params_files: [pkg://spray_description/config/state_publisher.yaml]
    required: false             # viewers lose the arm's frames, the run goes on
    parameters:
      robot_geometry: ${robot_geometry}

  # Priorities (where permitted; else the node runs at the normal one and the launcher says so): the world and the
  # control chain before anything else on the machine (the realtime benchmark: docs/RESULTS.md §5), the scene
  # localizer after them, the evaluator and the recorder at the normal priority.
  - name: simulator
    package: spray_sim
    executable: simulator
    priority: {nice: -10}
    params_files: [pkg://spray_sim/config/sim.yaml]
    parameters:
      mode: ${mode}
      robot_geometry: ${robot_geometry}   # every arm of the robot file, each with its hand camera
      use_sim_time: false       # it publishes /clock in lockstep; its own clock stays the wall clock
      startup_wait_for_recorder: ${record}   # the bag then holds the run from its first frame
      # ... and each frame waits for the bag to hold it (the recorder's progress): in lockstep the recording then
      # loses nothing, and its queue (what a crash can lose) stays at about a frame
      lockstep_wait_for_recorder: ${record}
      startup_wait_for_nodes: ["evaluator"]  # ... and the evaluator judges it from its first frame
      # the chain that answers a frame connected inside too: a first frame's features or twist sent before
      # their subscriber matched are lost, and the frame times out (seen under load)
      # (relative names: each arm's; lockstep_ack_topics in sim.yaml likewise)
      startup_wait_for_topics: ["perception/features", "servo/twist_cmd"]
      # wait for the scene localizer too (no frame dropped) and, with several arms, for the crop scheduler's
      # answer to each of its frames, every arm's share (relative: each arm's; one arm: the localizer's own): the
      # crops are assigned at the same sim time however loaded the machine (on one core the scheduler once took
      # its first frame two crops late and gave them out differently: issue 20's multi-host test)
      lockstep_scene_ack_topics: ["/perception/crops", "perception/crops"]
    exit_ends_run: true         # exit 0 when the row is done: the run is complete

  # The control chain (hand image -> features -> twist -> joint command): one process, one executor, so a
  # frame's answer is passed along without process switches (docs/RESULTS.md §4), by rclpy's EventsExecutor
  # (callbacks in arrival order, no wait set rebuilt per callback: half the latency of the single-threaded
  # one in the container). Listed downstream first: the single-threaded executor serves ready callbacks in node
  # order, so with it the driver answers a twist before the extractor starts on the next image. The scene
  # localizer stays out: its scene frames (tens of ms of work each) would hold up the chain.
  # per_arm: one copy per arm of the robot file, in the arm's namespace (one arm: the root namespace, as listed)
  - name: velocity_driver
    package: spray_arm_driver
    executable: velocity_driver
    per_arm: true
    priority: {nice: -10}       # the container takes its members' highest
    component: spray_arm_driver.driver_node:VelocityDriverNode
    container: control
    params_files: [pkg://spray_arm_driver/config/driver.yaml]   # its use_sim_time is replaced by the mode's
    parameters:
      backend: ${arm_backend}
      serial.port: ${run_dir}/arm_serial${arm}  # the serial_device's pty (backend serial)
      serial.publish_joint_states: false        # the simulator publishes /joint_states

  # The arm controller in the loop (--set arm_backend=serial): the reference firmware of docs/SERIAL_PROTOCOL.md
  # on a pty (spray_arm_driver/serial_device_node.py); the driver's serial backend talks to it, and it forwards
  # the commands it applies to the simulator (/arm/joint_velocity_cmd, stamped) and reports the simulator's
  # /joint_states back: the whole serial path, the simulator's arm as its motors.
  - name: serial_device
    package: spray_arm_driver
    executable: serial_device_hil
    per_arm: true
    enabled: ${serial_device}
    priority: {nice: -10}       # it is in the control loop
    config: spray_arm_driver.config:SerialDeviceConfig
    params_files: [pkg://spray_arm_driver/config/serial_device.yaml]
    parameters:
      link: ${run_dir}/arm_serial${arm}

  - name: planner
    package: spray_planner
    executable: planner
    per_arm: true
    component: spray_planner.planner_node:PlannerNode
    container: control
    params_files: [pkg://spray_planner/config/planner.yaml]
    parameters:
      method: ${method}
      robot_geometry: ${robot_geometry}   # its arm: the one of its namespace

  - name: moment_extractor
    package: spray_perception
    executable: moment_extractor
    per_arm: true
    component: spray_perception.moment_extractor_node:MomentExtractorNode
    container: control
    params_files: [pkg://spray_perception/config/perception.yaml]

  - name: scene_localizer
    package: spray_perception
    executable: scene_localizer
    priority: {nice: -5}
    params_files: [pkg://spray_perception/config/perception.yaml]
    parameters:
      robot_geometry: ${robot_geometry}

  # Several arms: shares the scene camera's crops out (/perception/crops -> <arm>/perception/crops), each to the
  # arm with the most time to spare, and says why on /scheduler/decisions (spray_planner/scheduler_node.py).
  - name: crop_scheduler
    package: spray_planner
    executable: crop_scheduler
    enabled: ${several_arms}
    params_files: [pkg://spray_planner/config/crop_scheduler.yaml]
    parameters:
      robot_geometry: ${robot_geometry}
    # what it reckons of the arms' moves is the planner's (one place: planner.yaml, --set planner.<name>=...)
    follow:
      spray_duration: planner.spray_duration
      min_window_time: planner.min_window_time
      arm_accel: planner.rendezvous_accel
      arm_speed: planner.preposition_speed
      joint_margin: planner.joint_margin
      default_diameter: planner.default_diameter
      taught_s_star_file: planner.taught_s_star_file

  # The live view (spray_live_view): the graph over the Foxglove WebSocket protocol, read-only (no client
  # publishing, no services), on 127.0.0.1:8765 (its YAML's host/port), every arm of the robot file. Off unless
  # --set live_view=true; at the normal priority like the recorder, below the world and the chain (at nice 10 a
  # lockstep run starved it: 30 s to start, no stop within 5 s); not required (losing it is reported, the run
  # goes on).
  - name: live_view
    package: spray_live_view
    executable: live_view
    enabled: ${live_view}
    required: false
    params_files: [pkg://spray_live_view/config/live_view.yaml]
    parameters:
      robot_geometry: ${robot_geometry}   # several arms: each arm's cameras, overlays and markers in its namespace
