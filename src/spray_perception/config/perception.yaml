# Parameters of the perception nodes (spray_perception). Load with --ros-args --params-file perception.yaml.
# It holds every parameter of both nodes, the one place of their values (declared with unit, range and description from
# spray_perception/config.py: MomentExtractorConfig, SceneLocalizerConfig; tests/unit/test_config_files.py checks
# this file against them). Units: px for image quantities, m and s otherwise.
#
# Segmentation (segmentation.py): ExG/2 = (2G - R - B)/2 thresholded at max(Otsu, min_threshold); an image whose
# two Otsu classes differ by less than min_contrast holds no leaf.

moment_extractor:
  ros__parameters:
    image_transport: raw        # raw: sensor_msgs/Image on /hand_camera/image_raw | compressed: .../image_raw/compressed
    segmentation:
      min_threshold: 30.0       # ExG/2 floor (0..255): soil never reaches it, leaves do
      min_contrast: 25.0        # ExG/2 difference of the two Otsu classes below which the image holds no leaf
      open_kernel: 3            # px (0/1: off): removes speckle
      close_kernel: 3           # px (0/1: off): closes texture gaps along the edge
      fill_holes: true          # veins, specular spots
      refine: true              # 2nd threshold pass at the midpoint of the leaf and soil ExG levels
      min_area: 30.0            # px² at full resolution: smaller blobs are noise
      max_area_fraction: 1.0    # of the image: larger blobs are rejected
      scale: 1                  # full resolution: the features must be sub-pixel accurate
      border_margin: 0          # px: a blob this close to the image edge touches the border
    tracking:
      gate_px: 80.0             # the target may move this much between frames (jolts included)
      max_area_ratio: 2.0       # area change factor of the same blob between frames
      max_missed: 3             # frames without the target before it is re-acquired
      use_roi: true             # segment around the last target only (see scripts/bench_perception.py)
      roi_margin_px: 60.0       # around the last target's bounding box

scene_localizer:
  ros__parameters:
    image_transport: raw        # raw: sensor_msgs/Image on /scene_camera/image_raw | compressed: .../image_raw/compressed
    segmentation:
      min_threshold: 30.0       # ExG/2 floor (0..255): soil never reaches it, leaves do
      min_contrast: 25.0        # ExG/2 difference of the two Otsu classes below which the image holds no leaf
      open_kernel: 3            # px (0/1: off): removes speckle
      close_kernel: 3           # px (0/1: off): closes texture gaps along the edge
      fill_holes: true          # veins, specular spots
      refine: true              # 2nd threshold pass at the midpoint of the leaf and soil ExG levels
      min_area: 80.0            # px² at full resolution: smaller blobs are noise
      max_area_fraction: 0.5    # of the image: larger blobs are rejected
      scale: 2                  # half resolution: about 2x faster, crop positions still well under 10 mm
      border_margin: 0          # px: a blob this close to the image edge touches the border
    canopy_height: 0.125        # m, canopy plane in base_link (the sim's default leaves are 0.05-0.20 m high)
    robot_geometry: ""          # robot.yaml with the scene camera's mounting ("" = spray_core's, as the simulator)
    tracking:
      gate_m: 0.08              # m: max distance of a detection from a track's prediction
      coast_time: 1.0           # s a track is kept (predicted) without detections
      confirm_observations: 2   # before a track is published
      position_gain: 1.0         # publish the raw detection (the prediction lags after a speed step)
    velocity:
      window: 0.5               # s: after a speed step the estimate has the new speed once the window has passed
      min_span: 0.1             # s the fit's observations must span
      outlier_floor: 0.002      # m, residual floor of the outlier rejection
      from_ground: true         # velocity and travel from the soil's motion (the crop tracks' fit is the fallback)
    parallax:
      min_travel: 0.06          # m of travel over a track before its height comes from parallax (else the plane)
