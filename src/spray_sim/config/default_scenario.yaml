# Default scenario of the spray simulator: as hard as the paper's prototype experiment (Zhao et al. 2020,
# Table 1, docs/DESIGN.md "Running without the hardware"). Units: SI (m, s, rad, px). Every random draw comes from the
# seed (a node parameter), so the same file + seed gives the same world, jolts and noise.
#
# Frames (REP-103): odom fixed to the ground, the crop row along odom +x; base_link z = 0 on the ground, x forward.

row:
  num_leaves: 12              # leaves in the row (the node parameter num_leaves > 0 overrides it)
  first_leaf_x: 1.2           # m, odom x of the first leaf (the platform starts with base_link at x = 0)
  spacing: [0.40, 0.60]       # m, gap along the row between consecutive leaves (uniform)
  # row_y: odom y of the row line; default: spray_core/robot.yaml row_y (-0.34 m, right of the platform)
  lateral_offset: [0.015, 0.025]  # m, |offset| of each leaf from the row line: neighbours 30-50 mm apart
  lateral_mode: alternating   # alternating (+, -, +, ...) or random signs
  diameter: [0.030, 0.060]    # m, enclosing-circle diameter d of each leaf (uniform)
  leaf_width_ratio: [0.55, 0.75]  # width / length of each leaf's ovate body (uniform; 1: round, 0.3: elongated)
  canopy_height: [0.05, 0.20] # m, h1: height of the leaf centroid above the ground (uniform)
  max_tilt: 0.1745            # rad, |roll|, |pitch| of each leaf plane (uniform in +-10 deg)
  # Appearance: RGB base colour drawn per leaf around this, with veins and low-frequency mottling.
  leaf_color: [52, 140, 45]
  leaf_color_jitter: 18       # +- per channel
  texture_resolution: 0.0002  # m per texel of the leaf textures

soil:
  tile_size: 2048             # texels of the (periodic) soil tile; it repeats every tile_size * resolution
  resolution: 0.0005          # m per texel (the hand camera sees 0.23-0.65 mm per pixel)
  base_color: [120, 86, 58]   # RGB, brown
  num_stones: 260             # per tile: grey-brown pebbles
  stone_radius: [0.002, 0.012]
  dark_patch_fraction: 0.25   # share of the ground darkened (moist patches, organic matter)

platform:
  # Speed profile: `constant` (speed), `steps` (knots [t, v]: v holds from t to the next knot) or `ramps`
  # (knots [t, v]: linear in between). The last speed holds forever. The paper's two speed bands are
  # 0.10-0.15 and 0.25-0.30 m/s.
  speed_profile:
    type: ramps
    knots: [[0.0, 0.0], [1.0, 0.15]]
  jolts:
    enabled: true
    spacing: [0.5, 1.0]       # m of travel between obstacles (uniform): on average one every 0.75 m
    first_at: 0.3             # m of travel before the first obstacle may appear
    duration: [0.1, 0.3]      # s, each jolt (raised-cosine bump)
    max_dz: 0.008             # m, vertical displacement up to
    max_pitch: 0.0349         # rad, up to 2 deg
    max_roll: 0.0349          # rad, up to 2 deg
    min_fraction: 0.25        # each amplitude is uniform in [min_fraction, 1] * max (signs random for angles)

arm:
  # The mount base_link -> arm_base_link is spray_core/robot.yaml's arm_mount (one place for the robot's
  # geometry): (0, 0, 0.38) m, yaw -0.97 rad, so the row at row_y runs across the middle of the arm's spray
  # shell (base_link x in about [-0.22, 0.22] reachable with every joint well inside its range). A scenario may
  # override it with mount_xyz: [x, y, z] and mount_rpy: [r, p, y].
  # Initial joints: the IK of the ready pose, nozzle at base_link (ready_x, row_y, ready_height) with the image
  # top looking forward; or give initial_q: [q1, q2, q3, q4].
  ready_x: 0.15
  ready_height: 0.28
  # the robot file of the arms the robot carries ('': spray_core/robot.yaml, one arm); robot_two_arms.yaml (in
  # spray_core's package folder, or a path) carries two, each ready at ready_x from its own mount
  robot_geometry: ""

cameras:
  hand:
    # Eye-in-hand camera (hand_camera_optical, pose from the arm model). fx = fy = 566 px gives the paper's
    # s3* = 202 px for a leaf at depth 2.8 d (moments.SIZE_GAIN_K).
    width: 640
    height: 480
    fx: 566.0
    fy: 566.0
    cx: 319.5
    cy: 239.5
    rate: 30.0                # Hz
    noise_sigma: 3.0          # grey levels, Gaussian pixel noise (0: off)
    exposure: 0.004           # s, exposure time: linear motion blur from the camera motion (0: off)
    exposure_delay: 0.0       # s, the image stamped t shows the world at t - exposure_delay
    ground_interpolation: nearest  # soil sampling: nearest (3x faster; the PSF smooths it) or linear
    psf_sigma: 0.7            # px, 3x3 Gaussian lens blur (replaced by the motion blur kernel when moving)
    ground_scale: 1           # 1: ground at full resolution; 2: half resolution + bilinear upscale (no PSF)
    # Lens distortion (published in camera_info; the perception nodes rectify with it): plumb_bob with 5
    # coefficients [k1, k2, p1, p2, k3] or rational_polynomial with 8 [k1, k2, p1, p2, k3, k4, k5, k6]; zeros: an
    # ideal pinhole. E.g. a wide-angle USB camera: [-0.28, 0.09, 0.0012, -0.0008, -0.012].
    distortion_model: plumb_bob
    distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  scene:
    # Forward-looking scene camera on base_link, looking forward-down at the row 0.3-1.8 m ahead. Its mount is
    # spray_core/robot.yaml's scene_camera (above the row line, 0.70 m high, 45 deg down); override with
    # mount_xyz: [x, y, z] and mount_pitch: rad.
    width: 1296
    height: 966
    fx: 1100.0
    fy: 1100.0
    cx: 647.5
    cy: 482.5
    rate: 10.0
    noise_sigma: 3.0
    exposure: 0.004
    exposure_delay: 0.0
    ground_interpolation: nearest
    psf_sigma: 0.7
    ground_scale: 2           # the ground at half resolution, upscaled bilinearly (3x cheaper at 1296x966)
    distortion_model: plumb_bob   # as the hand camera's
    distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
