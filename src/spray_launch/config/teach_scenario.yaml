# The teach-in's world (spray_launch/config/teach.yaml): one leaf under the arm's ready pose (nozzle at base_link
# x = 0.15 m above the row line), the platform standing still, no jolts, a level leaf of d = 45 mm with its centroid
# 0.10 m above the ground: jog the nozzle down to 2.8 d = 0.126 m above it (nozzle at 0.226 m) and record.
# A partial scenario, merged over spray_sim's default_scenario.yaml.
row:
  num_leaves: 1
  first_leaf_x: 0.15
  lateral_offset: [0.0, 0.0]
  diameter: [0.045, 0.045]
  canopy_height: [0.10, 0.10]
  max_tilt: 0.0
platform:
  speed_profile:
    type: constant
    speed: 0.0
  jolts:
    enabled: false
