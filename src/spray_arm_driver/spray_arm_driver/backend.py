"""Where the driver's joint velocity commands go: the backend interface (no rclpy here).

A backend receives every command the driver publishes, in ACTIVE_JOINTS order, with the stamp of the twist it
answers. The `sim` backend (`sim_backend.SimBackend`) publishes them on /arm/joint_velocity_cmd for the simulator;
the `serial` backend (`serial_backend.SerialBackend`) sends them to the arm controller (docs/SERIAL_PROTOCOL.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class JointVelocityBackend(ABC):
    """Sends joint velocity commands to an arm."""

    name: str = ""

    @abstractmethod
    def send(self, stamp_ns: int, joint_names: tuple[str, ...], velocities: np.ndarray) -> None:
        """Command `velocities` (rad/s) for `joint_names`; `stamp_ns` = the stamp of the twist it answers."""

    def close(self) -> None:  # noqa: B027 (optional hook, a no-op by default)
        """Release the resources of the backend (the driver has already sent a zero command)."""
