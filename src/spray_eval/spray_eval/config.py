"""The evaluator node's configuration (no rclpy). The node declares its ROS parameters from it
(`spray_core.ros.params.declare_config`); the closed loop builds it from the shipped graph and judges its sprays
with the same `spray_duration`."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import setting

from .run_evaluation import FEATURES_MAX_AGE, NOZZLE_LATENCY, NOZZLE_REACTION, RunEvaluation


@dataclass(frozen=True)
class EvaluatorConfig:
    output_dir: str = setting(".", "directory of results.json (created if missing)")
    # effective: open >= 90 % of it
    spray_duration: float = setting(0.5, "nozzle open time per leaf the planner uses", unit="s", range=(0.05, 5.0))
    features_max_age: float = setting(
        FEATURES_MAX_AGE, "the nozzle may be open only with features this fresh", unit="s", range=(0.0, 5.0)
    )
    nozzle_reaction: float = setting(
        NOZZLE_REACTION,
        "time the planner may take to close the nozzle after the features went bad",
        unit="s",
        range=(0.0, 5.0),
    )
    # the stack's latency model: one hand frame period + 10 ms
    nozzle_latency: float = setting(
        NOZZLE_LATENCY, "a nozzle command answering the frame stamped t acts at t + this", unit="s", range=(0.0, 1.0)
    )
    robot_geometry: str = setting("", "robot file of the arms judged ('': spray_core's robot.yaml, one arm)")

    def evaluation(self) -> RunEvaluation:
        return RunEvaluation(self.spray_duration, self.features_max_age, self.nozzle_reaction, self.nozzle_latency)
