"""The velocity driver node's configuration (no rclpy): the driver core's settings (`DriverConfig`, flattened:
the parameters keep their names) and the node's own (backend, status rate). The node declares its ROS parameters
from it (`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import group, setting

from .velocity_filter import DriverConfig

BACKENDS = ("sim",)  # driver_node.BACKENDS has their classes (they need rclpy)


@dataclass(frozen=True)
class DriverNodeConfig:
    driver: DriverConfig = group(DriverConfig, prefix="")
    backend: str = setting("sim", "where the commands go: sim (/arm/joint_velocity_cmd)", choices=BACKENDS)
    status_rate: float = setting(
        10.0, "rate of /arm/driver_status (also at once on a status change)", unit="Hz", range=(0.1, 1000.0)
    )
