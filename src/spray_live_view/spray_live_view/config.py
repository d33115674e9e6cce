"""The live view node's configuration (no rclpy); the node declares its ROS parameters from it
(`spray_core.ros.params.declare_config`), the values live in `config/live_view.yaml`."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import ConfigError, setting


@dataclass(frozen=True)
class LiveViewConfig:
    host: str = setting("127.0.0.1", "address the WebSocket server listens on (127.0.0.1: this machine only)")
    port: int = setting(8765, "TCP port of the WebSocket server (0: any free port, logged)", range=(0, 65535))
    jpeg_quality: int = setting(75, "JPEG quality of the camera images sent to the viewer", range=(1, 100))
    hand_image_rate: float = setting(
        10.0, "most eye-in-hand images sent per second (wall clock)", unit="Hz", range=(0.1, 60.0)
    )
    scene_image_rate: float = setting(
        4.0, "most scene camera images sent per second (wall clock)", unit="Hz", range=(0.1, 60.0)
    )
    marker_rate: float = setting(
        20.0, "most nozzle / spray spot marker updates sent per second (wall clock)", unit="Hz", range=(0.1, 200.0)
    )
    plan_max_age: float = setting(
        0.5,
        "s* and the image path are drawn while the plan is at most this older than the features",
        unit="s",
        range=(0.0, 10.0),
    )
    robot_geometry: str = setting(
        "",
        "robot file whose arms are shown, each in its namespace (robot_two_arms.yaml); '' the one-arm robot",
    )
    message_backlog: int = setting(
        256,
        "messages queued per client before the oldest is dropped (a slow link drops, never blocks)",
        range=(16, 100000),
    )

    def __post_init__(self):
        if not self.host.strip():
            raise ConfigError("host must not be empty (127.0.0.1: this machine only)")
