# Two arms in a line on the robot's right (issue 20): the front arm where robot.yaml has the single one, the rear one
# 0.95 m behind it. Each arm stays within ARM_HORIZONTAL_EXTENT (0.45 m) of its waist axis, so 0.95 m apart the
# two can never touch, and their reachable stretches of the row (about 0.5 m each, robot.yaml) are 0.42 m apart:
# no crop is ever in reach of both at once. Names are the arms' namespaces (/arm_front/...) and frame prefixes.
arms:
  - name: arm_front
    xyz: [0.0, 0.0, 0.38]     # m, arm_base_link origin in base_link
    rpy: [0.0, 0.0, -0.97]    # rad
  - name: arm_rear
    xyz: [-0.95, 0.0, 0.38]
    rpy: [0.0, 0.0, -0.97]
row_y: -0.30
scene_camera:
  xyz: [0.05, -0.30, 0.70]
  pitch: 0.785
