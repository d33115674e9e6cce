"""The planner node's configuration (no rclpy): the spray task's settings (`TaskConfig`) and the potential field's
(`PotentialFieldParams`), both flattened (the parameters keep their flat names), and the node's own (the
field-of-view margin, the plan preview, the nozzle watchdog, the robot geometry). The node declares its ROS
parameters from it (`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph and
makes its field with the same `field_params`."""

from __future__ import annotations

from dataclasses import dataclass, replace

from spray_core.camera import PinholeCamera
from spray_core.config import group, setting

from .crop_scheduler import SchedulerSettings
from .potential_field import PotentialFieldParams
from .task_config import TaskConfig


@dataclass(frozen=True)
class PlannerConfig:
    task: TaskConfig = group(TaskConfig, prefix="")
    # dof 3: (vx, vy, vz) with the heading held (the arm keeps its tool level); a 60 px band (the paper's 100 px is
    # for a 1000 px image)
    potential_field: PotentialFieldParams = group(
        PotentialFieldParams, prefix="", defaults={"fov_band": 60.0, "dof": 3}
    )
    fov_margin: float = setting(
        60.0, "field-of-view region: this far inside the image border", unit="px", range=(0.0, 200.0)
    )
    # computed after the twist is sent; the servo itself computes a plan only as far as it reads it
    plan_preview_steps: int = setting(
        15, "steps of each new plan published on /planner/path and /planner/image_waypoints", range=(1, 200)
    )
    # a preview step costs about 1 ms (the joint-limit field needs the arm's IK): at a replan every frame (realtime)
    # the 15-step preview held the control chain's executor up for 13-46 ms per frame
    plan_preview_period: float = setting(
        0.2,
        "a new plan is published at most this often, and only while "
        "/planner/path or /planner/image_waypoints has a subscriber",
        unit="s",
        range=(0.0, 10.0),
    )
    # the evaluator allows the nozzle open only with features at most 0.1 s old; the watchdog runs every 0.02 s
    features_timeout: float = setting(
        2.0 / 30.0, "no valid features for this long closes the nozzle", unit="s", range=(0.01, 5.0)
    )
    # a frame the arm has left (a stall, a queue)
    max_features_age: float = setting(
        2.0 / 30.0, "features answering an older frame are not planned on", unit="s", range=(0.001, 10.0)
    )
    future_stamp_tolerance: float = setting(
        0.05,
        "how far a stamp may lie ahead of the node clock before the message is rejected",
        unit="s",
        range=(0.0, 10.0),
    )
    robot_geometry: str = setting("", "robot.yaml to use ('': spray_core's)")
    # the teach-in's YAML (spray_planner/teach.py: the file and the rule)
    taught_s_star_file: str = setting(
        "", "taught s* YAML (spray_teach_teleop) whose spray pose s* follows ('': the computed, 2.8 d)"
    )

    def field_params(self, camera: PinholeCamera) -> PotentialFieldParams:
        """The potential field for the hand camera: its field-of-view region is the image less `fov_margin`."""
        m = self.fov_margin
        return replace(self.potential_field, fov_region=(m, camera.width - 1 - m, m, camera.height - 1 - m))


@dataclass(frozen=True)
class TeachConfig:
    """The teach-in teleop's settings (spray_planner/teach_node.py)."""

    output_file: str = setting("taught_s_star.yaml", "where the taught s* is written (YAML)")
    speed: float = setting(0.02, "jog speed at the start", unit="m/s", range=(0.001, 0.2))
    speed_step: float = setting(1.25, "factor of one speed up / down key", range=(1.01, 3.0))
    # the driver's own plausibility bounds are higher: a teach-in jog stays slow
    max_speed: float = setting(0.1, "jog speed bound", unit="m/s", range=(0.001, 0.2))
    record_frames: int = setting(5, "frames of the leaf at rest averaged into the taught s*", range=(1, 100))
    # the simulator's truth is for the simulator only; on a robot the user measures the height and types it
    height_source: str = setting(
        "typed",
        "the nozzle height above the leaf: typed (h <m> or r <m>) or truth (the simulator's)",
        choices=("typed", "truth"),
    )
    settle_time: float = setting(
        0.3, "after a record key, the arm comes to rest this long before frames are taken", unit="s", range=(0.0, 5.0)
    )
    record_timeout: float = setting(
        3.0, "a record that has not got its frames by then fails", unit="s", range=(0.1, 60.0)
    )
    max_features_age: float = setting(
        2.0 / 30.0,
        "features older than this against the newest hand frame are not recorded",
        unit="s",
        range=(0.001, 10.0),
    )
    input: str = setting(
        "auto",
        "keys from: auto (a terminal if stdin is one), terminal (single key presses) or lines",
        choices=("auto", "terminal", "lines"),
    )


@dataclass(frozen=True)
class CropSchedulerConfig:
    """The crop scheduler node's settings (spray_planner/scheduler_node.py): the assignment rule's
    (`crop_scheduler.SchedulerSettings`, flattened) and the node's own (the arms' reach as the planner reckons it,
    the platform velocity's freshness, the robot file)."""

    schedule: SchedulerSettings = group(SchedulerSettings, prefix="")
    joint_margin: float = setting(
        0.05, "reachable stretch: every joint this far inside its range (the planner's)", unit="rad", range=(0.0, 0.5)
    )
    default_diameter: float = setting(
        0.045, "leaf diameter when the scene camera gives none (the planner's)", unit="m", range=(0.001, 0.5)
    )
    velocity_timeout: float = setting(
        0.5,
        "crops stamped this long after the last platform velocity get no decision (velocity stale)",
        unit="s",
        range=(0.01, 10.0),
    )
    robot_geometry: str = setting(
        "", "robot file with the arms (arms:; '': spray_core's robot.yaml, one arm, which the scheduler refuses)"
    )
    taught_s_star_file: str = setting(
        "", "taught s* YAML whose spray height the arms' stretches are computed at ('': the computed, 2.8 d)"
    )
