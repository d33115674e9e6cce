"""The state publisher's configuration (no rclpy): which URDF and robot geometry it describes."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import setting

from .robot_description import load_robot_urdf


@dataclass(frozen=True)
class StatePublisherConfig:
    urdf_file: str = setting("", "the arm's URDF, rooted at arm_base_link ('': spray_core's spray_arm.urdf)")
    # the one place the simulator, the planner and the scene localizer read the robot's mounts from
    robot_geometry: str = setting("", "robot.yaml with the arm and scene camera mounts ('': spray_core's)")

    def robot_urdf(self) -> str:
        return load_robot_urdf(self.urdf_file, self.robot_geometry)
