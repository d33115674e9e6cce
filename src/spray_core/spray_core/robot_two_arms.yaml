# Two arms in a line on the robot's right (issue 20), 0.95 m apart and symmetric about base_link: the platform
# pitches and rolls about base_link's origin (spray_sim.platform), so an arm's mount x is the lever of a pitch
# jolt (2 deg at 0.95 m lifts the nozzle 33 mm, at 0.475 m 17 mm): on the same rows the symmetric layout sprayed
# 57 of 100 leaves at 400-500 mm/s where front-at-0 / rear-at-0.95 sprayed 49 (docs/RESULTS.md §12).
# Each arm stays within ARM_HORIZONTAL_EXTENT (0.45 m) of its waist axis, so 0.95 m apart the two can never touch,
# and their reachable stretches of the row (about 0.5 m each, robot.yaml) are 0.42 m apart: no crop is ever in
# reach of both at once. Names are the arms' namespaces (/arm_front/...) and frame prefixes (arm_front/...).
arms:
  - name: arm_front
    xyz: [0.475, 0.0, 0.38]   # m, arm_base_link origin in base_link
    rpy: [0.0, 0.0, -0.97]    # rad, as robot.yaml's single arm
  - name: arm_rear
    xyz: [-0.475, 0.0, 0.38]
    rpy: [0.0, 0.0, -0.97]
row_y: -0.30
scene_camera:
  xyz: [0.05, -0.30, 0.70]
  pitch: 0.785
