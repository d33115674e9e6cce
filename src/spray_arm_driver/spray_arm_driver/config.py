"""The velocity driver node's configuration (no rclpy): the driver core's settings (`DriverConfig`, flattened:
the parameters keep their names) and the node's own (backend, status rate). The node declares its ROS parameters
from it (`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import group, setting

from .controller_joints import controller_joint_index
from .velocity_filter import DriverConfig

BACKENDS = ("sim", "ros2_control", "serial")  # driver_node.BACKENDS has their classes (they need rclpy)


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
class SerialConfig:
    """The `serial` backend's link to the arm controller (docs/SERIAL_PROTOCOL.md); parameters `serial.*`."""

    port: str = setting("/dev/ttyACM0", "serial device of the arm controller (or a pty / its symlink)")
    baud: int = setting(1000000, "line rate (8N1); a pty ignores it", unit="bit/s", range=(1200, 12000000))
    open_timeout: float = setting(10.0, "wait this long for the port to appear and open", unit="s", range=(0.0, 600.0))
    handshake_timeout: float = setting(
        1.0, "HELLO without HELLO_ACK this long -> the driver refuses to start", unit="s", range=(0.01, 60.0)
    )
    hello_interval: float = setting(0.1, "HELLO repeated this often until answered", unit="s", range=(0.001, 10.0))
    state_timeout: float = setting(
        0.1, "no frame from the device this long -> link reported lost", unit="s", range=(0.001, 10.0)
    )
    heartbeat_period: float = setting(0.1, "host HEARTBEAT period (link liveness)", unit="s", range=(0.001, 10.0))
    publish_joint_states: bool = setting(
        True, "publish the device's joint states on /joint_states (false when a simulator publishes them)"
    )


@dataclass(frozen=True)
class DriverNodeConfig:
    driver: DriverConfig = group(DriverConfig, prefix="")
    backend: str = setting(
        "sim",
        "where the commands go: sim (/arm/joint_velocity_cmd), ros2_control (a JointGroupVelocityController), "
        "serial (the arm controller)",
        choices=BACKENDS,
    )
    ros2_control: Ros2ControlConfig = group(Ros2ControlConfig)
    status_rate: float = setting(
        10.0, "rate of /arm/driver_status (also at once on a status change)", unit="Hz", range=(0.1, 1000.0)
    )
    serial: SerialConfig = group(SerialConfig)


@dataclass(frozen=True)
class SerialDeviceConfig:
    """The reference arm controller in the loop (`serial_device_node.py`): its pty and its firmware settings."""

    link: str = setting("/tmp/spray_arm_serial", "symlink to the device's pty: the driver's serial.port")
    watchdog: float = setting(0.05, "no command this long -> the motors stop", unit="s", range=(0.001, 60.0))
    state_rate: int = setting(100, "JOINT_STATE stream rate", unit="Hz", range=(1, 5000))
