"""The velocity driver node's configuration (no rclpy): the driver core's settings (`DriverConfig`, flattened:
the parameters keep their names) and the node's own (backend, status rate). The node declares its ROS parameters
from it (`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import group, setting

from .controller_joints import controller_joint_index
from .velocity_filter import DriverConfig

BACKENDS = ("sim", "ros2_control")  # driver_node.BACKENDS has their classes (they need rclpy)


@dataclass(frozen=True)
class Ros2ControlConfig:
    """The `ros2_control` backend: the forward_command_controller (velocity interface) the commands go to."""

    command_topic: str = setting(
        "/velocity_controller/commands", "the controller's commands topic (std_msgs/Float64MultiArray)"
    )
    joints: tuple = setting(
        ACTIVE_JOINTS, "the controller's joints parameter, in its order (ours among them; extra joints get 0)"
    )

    def __post_init__(self):
        if not self.command_topic.strip():
            raise ValueError("ros2_control.command_topic is empty")
        try:
            controller_joint_index(self.joints, ACTIVE_JOINTS)
        except ValueError as exc:
            raise ValueError(f"ros2_control.joints: {exc}") from None


@dataclass(frozen=True)
class DriverNodeConfig:
    driver: DriverConfig = group(DriverConfig, prefix="")
    backend: str = setting(
        "sim",
        "where the commands go: sim (/arm/joint_velocity_cmd), ros2_control (a JointGroupVelocityController)",
        choices=BACKENDS,
    )
    ros2_control: Ros2ControlConfig = group(Ros2ControlConfig)
    status_rate: float = setting(
        10.0, "rate of /arm/driver_status (also at once on a status change)", unit="Hz", range=(0.1, 1000.0)
    )
