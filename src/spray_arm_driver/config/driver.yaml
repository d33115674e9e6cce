# Every parameter of the velocity driver, the one place of their values (declared with unit, range and description
# from spray_arm_driver/config.py: DriverNodeConfig; tests/unit/test_config_files.py checks this file against it).
# Run: velocity_driver --ros-args --params-file config/driver.yaml
velocity_driver:
  ros__parameters:
    use_sim_time: false            # true in lockstep runs (the simulator publishes /clock)
    backend: sim                   # sim: sensor_msgs/JointState on /arm/joint_velocity_cmd; ros2_control (below); serial: the arm controller (docs/SERIAL_PROTOCOL.md)
    # backend ros2_control: std_msgs/Float64MultiArray for a velocity_controllers/JointGroupVelocityController
    # (config/ros2_control_controllers.yaml): its commands topic, and its `joints` parameter in its order (every one
    # of waist, shoulder, elbow, wrist_roll among them; a joint the driver does not drive gets 0)
    ros2_control:
      command_topic: /velocity_controller/commands
      joints: [waist, shoulder, elbow, wrist_roll]
    control_rate: 100.0            # Hz: commands on the node clock, plus one at once on every twist
    command_timeout: 0.05          # s without an accepted twist -> decelerate to zero (STALE)
    joint_state_timeout: 0.05      # s without /joint_states -> decelerate to zero (STALE)
    joint_limit_margin: 0.02       # rad: commands stop each joint this far inside its limits
    limit_braking_fraction: 0.5    # share of QDD_MAX the joint-limit braking rule plans with
    actuation_delay: 0.075         # s from a command to its effect (frame + 10 ms + motor lag): braking plans from there until measured
    jacobian_lookahead: 0.075      # s: the Jacobian is taken where the joints will be when the command acts (until measured)
    singular_threshold: 0.02       # sigma_min of the reduced camera Jacobian where damping starts
    max_damping: 0.05              # damping at sigma_min = 0
    status_rate: 10.0              # Hz of /arm/driver_status (and at once on every status change)
    max_twist_age: 0.0666667       # s: a twist answering a frame older than two frame periods is not executed (LATE)
    transport_allowance: 0.010     # s a command may take to leave the driver and reach the arm: that close to max_twist_age (+ a period) a held twist only brakes
    future_stamp_tolerance: 0.05   # s a stamp may lie ahead of the node clock (lockstep: /clock may lag a frame)
    max_linear_speed: 2.0          # m/s: faster twists are rejected as implausible (the tool reaches about 1 m/s)
    max_angular_speed: 6.0         # rad/s: plausibility bound of wz
    backend_watchdog: 0.05         # s the arm holds the last command on its own when commands stop (its watchdog)
    measure_delay: true            # estimate the command -> effect delay online; the two delays above are its priors
    serial:                        # the serial backend (backend: serial): the arm controller's link, docs/SERIAL_PROTOCOL.md
      port: /dev/ttyACM0           # the controller's serial device (or a pty / its symlink: serial_device --link)
      baud: 1000000                # bit/s, 8N1 (a pty ignores it)
      open_timeout: 10.0           # s to wait for the port to appear and open
      handshake_timeout: 1.0       # s: no HELLO_ACK by then -> the driver refuses to start
      hello_interval: 0.1          # s between HELLOs until answered
      state_timeout: 0.1           # s without a frame from the device -> link lost (ERROR on /diagnostics)
      heartbeat_period: 0.1        # s between host HEARTBEATs
      publish_joint_states: true   # the device's joint states on /joint_states (false when a simulator publishes them)
