# Every parameter of the planner node, the one place of their values (declared with unit, range and description
# from spray_planner/config.py: PlannerConfig; tests/unit/test_config_files.py checks this file against it).
planner:
  ros__parameters:
    method: "potential_field"  # the servo: potential_field (the paper's method), baseline (ref. [6]) or an ablation variant (spray_core.methods)
    servo_gain: 8.0  # IBVS gain λ, 1/s
    visual_period: 0.033333333  # eye-in-hand frame period, s
    alpha1: 0.35  # position attraction α1 (eq. 7), fraction per step
    alpha2: 0.01  # velocity attraction α2 (eq. 8), s
    beta: 1.0  # field-of-view repulsion scale β (eq. 14)
    gamma: 1.0  # joint-limit repulsion scale γ (eq. 14)
    fov_margin: 60.0  # field-of-view region: this far inside the image border, px
    fov_band: 60.0  # field-of-view influence distance d (eq. 10), px
    joint_band: 0.1  # joint-limit influence distance θ (eq. 12), rad (the paper: 0.3; the arm's shell is thin)
    step_max: 0.02  # longest planned step ε_max (eq. 15), m
    spray_duration: 0.5  # nozzle open time per crop, s
    target_timeout: 2.5  # time allowed to converge, s
    lost_timeout: 0.25  # time without valid features before the target is lost, s
    converge_px: 16.0  # centroid error to start spraying, px (0.1 d is 20 px; PLANNER_DECISIONS.md §9.16)
    converge_size: 0.05  # relative size error to start spraying (the 5 % height tolerance)
    min_window_time: 1.2  # a crop must stay reachable this long to be started, s
    acquire_deadline: 1.0  # a crop not in view with less than this left in the window is skipped, s (0: off)
    converge_px_hurried: 16.0  # ... or this, once the crop has less than hurry_time + the spray left, px (0: off; now converge_px itself)
    hurry_time: 0.3  # s; also: a spray a jolt cut short is done again only with the spray + this left in the window
    converge_frames: 1  # consecutive frames within the tolerances to spray
    converge_rate_px: 4.0  # ... with the centroid moving less than this per frame, px (0: not checked)
    converge_stop_accel: 1.2  # ... or, instead of that rate, the centroid coming to rest within the tolerance if the arm brakes at this, m/s² (0: the rate test)
    rendezvous_accel: 1.2  # its braking, m/s² (the arm reaches ~1.8 m/s² along the row)
    rendezvous_gain: 12.0  # its linear zone near the aim, 1/s
    latency: 0.075  # frame to command effect, s: the rendezvous predicts the nozzle that far ahead (0: off)
    hand_image_delay: 0.0  # the hand camera's exposure -> stamp delay, s (where the estimate starts)
    scene_image_delay: 0.0  # the scene camera's exposure -> stamp delay, s (where the estimate starts)
    estimate_image_delays: true  # estimate both from the leaves (spray_planner/image_delay.py); false: hold them
    joint_margin: 0.05  # reachable window: joints this far inside their range, rad
    preposition_speed: 0.6  # pre-positioning speed bound, m/s
    hand_diameter_weight: 0.7  # eye-in-hand leaf diameter's weight against the scene camera's in s* (0: scene only)
    default_diameter: 0.045  # leaf diameter when the scene camera gives none, m
    plan_preview_steps: 15  # steps of each new plan published on /planner/path and /planner/image_waypoints
    plan_preview_period: 0.2  # s: a new plan published at most this often, and only with a subscriber
    features_timeout: 0.08  # no features for this long closes the nozzle, s (the evaluator allows the nozzle open
    # only with features at most 0.1 s old; the watchdog runs every 0.02 s)
    max_features_age: 0.0666667  # features answering a frame older than this are not planned on, s (two frames)
    future_stamp_tolerance: 0.05  # a stamp may lie this far ahead of the node clock before the message is rejected, s
    handover_px: 20.0  # the rendezvous, aimed from the eye-in-hand view, goes on while the centroid is further than this from s*, px (0: the servo from the first whole view)
    release_lead: 0.034  # the arm turns to the next crop this long before the spray ends (a twist acts a latency after its frame), s
    respray_px: 18.0  # during a spray, a centroid further than this from s* closes the nozzle and the leaf is sprayed anew, px (0: never)
    measure_latency: true  # the rendezvous predicts with the measured frame -> effect latency (`latency` until then)
    robot_geometry: ""  # robot.yaml to use (empty: spray_core's)
    taught_s_star_file: ""  # taught s* YAML (spray_teach_teleop; spray_planner/teach.py); "": the computed s* (2.8 d)
