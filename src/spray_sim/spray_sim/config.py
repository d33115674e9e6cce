"""The simulator node's configuration (no rclpy): the simulation core's settings (`SimConfig` with the arm's
`ArmDynamicsConfig`, flattened: the parameters keep their names) and the node's own (mode, scenario, lockstep and
start-up handshakes, realtime pacing, the nozzle's deadman, threads, status). The node declares its ROS parameters
from it (`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph and runs the
same scenario (`SimulatorConfig.scenario`)."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import group, setting
from spray_core.ros import topics  # names only, no rclpy

from .nozzle import DEFAULT_TIMEOUT as NOZZLE_TIMEOUT
from .scenario import Scenario, load_scenario, merge_scenario
from .simulation import SimConfig

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class SimulatorConfig:
    mode: str = setting(
        "lockstep", "lockstep (publishes /clock, waits for the acks) or realtime (wall clock)", choices=MODES
    )
    scenario_file: str = setting("", "scenario YAML ('': the package's config/default_scenario.yaml)")
    seed: int = setting(0, "random seed of the scenario, jolts and noise", range=(0, 2**31 - 1))
    num_leaves: int = setting(0, "leaves in the row (0: the scenario's row.num_leaves)", range=(0, 10000))
    robot_geometry: str = setting(
        "", "robot file of the arms ('': the scenario's arm.robot_geometry; robot_two_arms.yaml: two arms)"
    )
    lockstep_ack_topics: tuple = setting(
        (topics.JOINT_VELOCITY_CMD,),
        "topics whose header.stamp acknowledges a hand frame (a relative name: every arm's; [''] = free-run)",
    )
    lockstep_scene_ack_topics: tuple = setting(
        ("",),
        "topics whose header.stamp acknowledges a scene frame, e.g. ['/perception/crops'] so the scene localizer "
        "keeps up; a relative name: every arm's (each arm's share of the crop scheduler) ([''] = none)",
    )
    lockstep_timeout: float = setting(1.0, "wall time to wait for the acks of a frame", unit="s", range=(0.001, 600.0))
    startup_wait_for_recorder: bool = setting(
        False, "lockstep: before the first frame, wait (up to startup_timeout) until the recorder subscribed"
    )
    recorder_node: str = setting("spray_bag_recorder", "node name of the recorder that startup waits for")
    # so the recording keeps up and loses nothing; a recorder silent for 3 frames in a row is waited for no more
    lockstep_wait_for_recorder: bool = setting(
        False, "lockstep: each frame also waits for the recorder's progress (recorder_progress_topic) to reach it"
    )
    recorder_progress_topic: str = setting(
        "/recorder/progress", "the recorder's sensor_msgs/TimeReference: the stamp up to which the bag holds the run"
    )
    # e.g. the inner links of the chain that answers a frame, whose first messages are lost if sent before they
    # connect
    startup_wait_for_topics: tuple = setting(
        ("",),
        "lockstep: before the first frame, wait (up to startup_timeout) "
        "until each of these topics has a publisher and a subscriber "
        "([''] = none)",
    )
    # e.g. ['evaluator'], so that it judges the run from its first frame
    startup_wait_for_nodes: tuple = setting(
        ("",),
        "lockstep: before the first frame, wait (up to startup_timeout) "
        "until each of these nodes subscribes to one of the simulator's "
        "topics ([''] = none)",
    )
    startup_timeout: float = setting(
        10.0, "wall time to wait for the ack publishers and image subscribers", unit="s", range=(0.0, 600.0)
    )
    sim: SimConfig = group(SimConfig, prefix="")
    # clock offsets between hosts
    future_stamp_tolerance: float = setting(
        0.01, "realtime: how far a command's stamp may lie ahead of the wall clock", unit="s", range=(0.0, 10.0)
    )
    stall_threshold: float = setting(
        1.0 / 30.0,
        "realtime: how far behind the wall clock the simulator counts itself as stalled",
        unit="s",
        range=(0.001, 10.0),
    )
    nozzle_timeout: float = setting(
        NOZZLE_TIMEOUT,
        "sim time without a nozzle command -> the open nozzle closes itself",
        unit="s",
        range=(0.001, 10.0),
    )
    hand_encoding: str = setting(
        "rgb8",
        "the hand camera's image encoding (bayer_rggb8: a machine-vision camera's raw mosaic, a third of the bytes)",
        choices=("rgb8", "bayer_rggb8"),
    )
    opencv_threads: int = setting(2, "cv2.setNumThreads for rendering (0: OpenCV's default)", range=(0, 16))
    status_period: float = setting(1.0, "wall time between /diagnostics status reports", unit="s", range=(0.05, 60.0))

    def scenario(self, overrides: dict | None = None) -> Scenario:
        """The scenario this configuration runs: `scenario_file` with `seed`, `num_leaves` (> 0: the row's number
        of leaves), then the nested `overrides` (the closed loop's speed profile, ...) merged over it."""
        over: dict = {"row": {"num_leaves": int(self.num_leaves)}} if self.num_leaves > 0 else {}
        if self.robot_geometry:
            over["arm"] = {"robot_geometry": self.robot_geometry}
        over = merge_scenario(over, overrides or {})
        return load_scenario(self.scenario_file or None, int(self.seed), over or None)
