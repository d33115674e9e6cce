# Every parameter of the live view node, the one place of their values (declared with unit, range and description
# from spray_live_view/config.py: LiveViewConfig; tests/unit/test_live_view.py checks this file against it).
# Run: ros2_ws/install/spray_live_view/lib/spray_live_view/live_view --ros-args --params-file config/live_view.yaml
# In the graph: scripts/run.sh python scripts/launch.py --set live_view=true, then connect Foxglove to
# ws://127.0.0.1:8765 and import layouts/spray_layout.json.
live_view:
  ros__parameters:
    host: "127.0.0.1"        # this machine only; another address exposes a read-only view of the robot
    port: 8765               # Foxglove's default
    jpeg_quality: 75         # 640x480 hand frame: about 40 kB
    hand_image_rate: 10.0    # Hz (wall clock), of the camera's 30
    scene_image_rate: 4.0    # Hz (wall clock), of the camera's 10 (1296x966: the costliest to encode)
    marker_rate: 20.0        # Hz (wall clock): nozzle, spray spot, spray line
    plan_max_age: 0.5        # s: older plans are not drawn on the hand image
    robot_geometry: ""       # the robot file: '' the one-arm robot; in the graph, the graph's (every arm shown)
    message_backlog: 256     # per client; the oldest message is dropped when a client falls behind
