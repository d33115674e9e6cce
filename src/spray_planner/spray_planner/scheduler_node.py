"""Crop scheduler node: the scene camera's crops shared among the arms of one robot, each crop to one arm.

A thin shell over `crop_scheduler.CropScheduler` (the rule, its reasons and its safety argument are in that
module's docstring). In: /perception/crops (spray_interfaces/CropArray, base_link), /perception/platform_velocity
(geometry_msgs/TwistWithCovarianceStamped) and each arm's `<arm namespace>/planner/task_state`
(spray_interfaces/SprayTaskState). Out, for every input CropArray (even an empty one): each arm's
`<arm namespace>/perception/crops`, a CropArray with the input's header and only the crops assigned to that arm
and not yet sprayed, in the order of the row (a crop of this frame as the scene camera gave it; one it no longer
sees, e.g. under the robot, predicted to the frame's stamp from its last sighting and the platform's travel, so a
crop re-assigned to the rear arm reaches that arm's planner); the planner of each arm, run in its namespace,
reads its own (the shares' publishers are created once the crops have a publisher: in lockstep the simulator,
which waits for them, then starts on a scheduler already fed). The decisions on /scheduler/decisions
(diagnostic_msgs/DiagnosticArray, only when there are new ones: one DiagnosticStatus per decision, name
"crop_scheduler", message = the reason, values crop_id, arm ("" = none), spare_s, t; level OK for an arm, WARN
for none, ERROR for a conflict), each also logged; the node's health on /diagnostics.

The arms are the robot file's (`robot_geometry`: a file with `arms:`, e.g. spray_core's robot_two_arms.yaml); a
robot with one unnamed arm is refused (exit 2), its per-arm topic would be the input itself. Each arm's stretch of
the row for a crop: `crop_scheduler.stretch_from_window` (the planner's reachable window at the crop's y and spray
height, `joint_margin` and `taught_s_star_file` as the planner's).

Bad input is never scheduled on: a crop with a non-finite position is dropped from the frame (an ERROR on
/diagnostics); without a platform velocity, with one not finite or older than `velocity_timeout` against the
crops' stamp, no assignment is made or changed (a WARN; the assignments made so far still go out); a task state
with an unknown state is ignored (an ERROR).
"""

from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistWithCovarianceStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from spray_core.arm_model import ArmModel
from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import stamp_to_sec
from spray_core.ros.diagnostics import DiagnosticsReporter, format_value
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import Crop, CropArray, SprayTaskState

from .config import CropSchedulerConfig
from .crop_scheduler import CropScheduler, Decision, SchedulerArm, SeenCrop, stretch_from_window
from .teach import spray_pose_from_file

NODE_NAME = "crop_scheduler"
DECISION_NAME = "crop_scheduler"  # DiagnosticStatus.name of each decision
OUTPUTS_POLL_S = 0.05  # s (steady) between looks for the crops' publisher before the shares are opened
TASK_STATES = ("IDLE", "PREPOSITION", "TARGET", "SPRAY", "RELEASE", "ABORT")


def decision_status(d: Decision, hardware_id: str = "") -> DiagnosticStatus:
    """One decision as a DiagnosticStatus (name "crop_scheduler", message the reason; crop_id, arm, spare_s, t)."""
    status = DiagnosticStatus()
    level = DiagnosticStatus.ERROR if d.kind == "conflict" else DiagnosticStatus.OK if d.arm else DiagnosticStatus.WARN
    status.level = level
    status.name = DECISION_NAME
    status.message = d.reason
    status.hardware_id = hardware_id
    status.values = [
        KeyValue(key="crop_id", value=str(d.crop_id)),
        KeyValue(key="arm", value=d.arm),
        KeyValue(key="spare_s", value=format_value(float(d.spare))),
        KeyValue(key="t", value=f"{d.t:.6f}"),
    ]
    return status


def _copy_crop(c: Crop, position=None) -> Crop:
    out = Crop()
    out.id = c.id
    if position is None:
        out.position = c.position
    else:
        out.position.x, out.position.y, out.position.z = (float(v) for v in position)
    out.diameter = c.diameter
    out.position_stddev = c.position_stddev
    out.observations = c.observations
    out.last_seen = c.last_seen
    return out


class CropSchedulerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "scheduling")
        self.config = declare_config(self, CropSchedulerConfig)
        self.p = p = Params(to_values(self.config))
        check_unknown_parameters(self, p.names(), diagnostics=self.diag)
        try:  # a bad robot file, a one-arm robot or a bad taught file refuses the start (exit 2)
            self.geometry = RobotGeometry.load(p.robot_geometry or None)
            height_factor = spray_pose_from_file(p.taught_s_star_file).height_factor
            self.outputs = {a.name: topics.arm_topic(a.namespace, topics.ARM_CROPS) for a in self.geometry.arms}
            if topics.CROPS in self.outputs.values() or any(not a.name for a in self.geometry.arms):
                raise InvalidInputError(
                    f"the crop scheduler needs a robot with named arms (`arms:` in the robot file), got "
                    f"{p.robot_geometry or 'spray_core robot.yaml'} with arms {list(self.geometry.arm_names)}: "
                    f"an unnamed arm's crops would be the input topic {topics.CROPS} itself (one arm needs no "
                    "scheduler: its planner reads the scene localizer)"
                )
        except InvalidInputError as exc:
            self.diag.error(str(exc))
            raise
        model = ArmModel()
        cfg = self.config.schedule
        arms = [
            SchedulerArm(
                a.name,
                stretch_from_window(a.base_from_arm, p.joint_margin, height_factor, p.default_diameter, model),
                cfg.arm_accel,
                cfg.arm_speed,
            )
            for a in self.geometry.arms
        ]
        self.scheduler = CropScheduler(arms, cfg)
        self.v: float | None = None  # m/s along the row (None: none yet, or the last one not finite)
        self.v_stamp: float | None = None
        self._last: dict[int, Crop] = {}  # each crop's last sighting, for the crops no longer seen
        self.frames = 0
        self.rejected = 0

        # Each arm's share is opened once this node sees the crops' publisher (below): the simulator's lockstep
        # waits for these publishers before its first frame, so by then this node is fed from that frame on (on
        # a loaded machine its subscription once matched the scene localizer seconds after the run began, its
        # first frame two crops in, and the crops were given out differently).
        self.pub_arm: dict = {}
        self._outputs_timer = self.create_timer(
            OUTPUTS_POLL_S, self._open_outputs, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )  # the steady clock: /clock only starts after the simulator's startup
        self.pub_decisions = self.create_publisher(DiagnosticArray, topics.SCHEDULER_DECISIONS, qos.EVENT_QOS)
        self.create_subscription(CropArray, topics.CROPS, self.on_crops, qos.COMMAND_QOS)
        self.create_subscription(
            TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, self.on_velocity, qos.COMMAND_QOS
        )
        self.state_topics = {a.name: topics.arm_topic(a.namespace, topics.TASK_STATE) for a in self.geometry.arms}
        for name, topic in self.state_topics.items():
            self.create_subscription(
                SprayTaskState, topic, lambda msg, arm=name: self.on_task_state(arm, msg), qos.AUDIT_QOS
            )
        self.get_logger().info(
            f"crop scheduler up: {topics.CROPS} -> "
            + ", ".join(self.outputs.values())
            + f"; decisions on {topics.SCHEDULER_DECISIONS}"
        )

    def _open_outputs(self, fed: bool = False) -> None:
        """Create each arm's share publisher once the crops and the platform velocity have a publisher (`fed`: a
        frame came, so they have)."""
        if self.pub_arm or not (
            fed or all(self.count_publishers(t) > 0 for t in (topics.CROPS, topics.PLATFORM_VELOCITY))
        ):
            return
        self.pub_arm = {
            name: self.create_publisher(CropArray, topic, qos.COMMAND_QOS) for name, topic in self.outputs.items()
        }
        self._outputs_timer.cancel()

    # ------------------------------------------------------------------------------------------------ inputs
    def on_velocity(self, msg: TwistWithCovarianceStamped) -> None:
        lin = msg.twist.twist.linear
        if not all(math.isfinite(v) for v in (lin.x, lin.y, lin.z)):
            self.v, self.v_stamp = None, None  # nothing scheduled on it, nor on the one before
            self.diag.error("non-finite platform velocity: no assignment until a finite one comes")
            return
        self.v, self.v_stamp = float(lin.x), stamp_to_sec(msg.header.stamp)

    def _speed(self, t: float) -> tuple[float | None, str]:
        """The platform's speed along the row for crops stamped t, or None and why not."""
        if self.v is None:
            return None, f"no (finite) platform velocity on {topics.PLATFORM_VELOCITY}"
        age = t - self.v_stamp
        if age > self.p.velocity_timeout:
            return None, f"platform velocity stale ({age:.2f} s older than the crops)"
        return self.v, ""

    def on_task_state(self, arm: str, msg: SprayTaskState) -> None:
        if msg.state not in TASK_STATES:
            self.rejected += 1
            self.diag.error(f"task state of {arm} ignored: unknown state {msg.state!r}", rejected=self.rejected)
            return
        t = stamp_to_sec(msg.header.stamp)
        decisions = self.scheduler.report(arm, t, msg.state, int(msg.crop_id), msg.reason)
        self._publish_decisions(msg.header.stamp, decisions)

    def on_crops(self, msg: CropArray) -> None:
        t0 = time.perf_counter()
        self._open_outputs(fed=True)
        t = stamp_to_sec(msg.header.stamp)
        seen, bad = [], []
        for c in msg.crops:
            xyz = (c.position.x, c.position.y, c.position.z)
            if not all(math.isfinite(v) for v in xyz):
                bad.append(int(c.id))
                continue
            seen.append(SeenCrop(int(c.id), *xyz, float(c.diameter)))
            self._last[int(c.id)] = c
        speed, why = self._speed(t)
        decisions = self.scheduler.update(t, seen, speed)
        self._publish_arms(msg, t, {c.id for c in seen})
        self._publish_decisions(msg.header.stamp, decisions)
        for cid in [cid for cid in self._last if cid not in self.scheduler.crops]:
            del self._last[cid]
        self.frames += 1
        self._health(len(msg.crops), bad, why, time.perf_counter() - t0)

    # ----------------------------------------------------------------------------------------------- outputs
    def _publish_arms(self, msg: CropArray, t: float, current: set) -> None:
        by_id = {int(c.id): c for c in msg.crops}
        for name, pub in self.pub_arm.items():
            out = CropArray()
            out.header = msg.header
            for cid in self.scheduler.assigned(name):
                if cid in current:
                    out.crops.append(by_id[cid])
                elif cid in self._last:
                    out.crops.append(_copy_crop(self._last[cid], self.scheduler.position_at(cid, t)))
            pub.publish(out)

    def _publish_decisions(self, stamp, decisions) -> None:
        if not decisions:
            return
        array = DiagnosticArray()
        array.header.stamp = stamp
        hw = self.get_fully_qualified_name()
        array.status = [decision_status(d, hw) for d in decisions]
        self.pub_decisions.publish(array)
        log = self.get_logger()
        for d in decisions:
            line = f"crop {d.crop_id} -> {d.arm or 'none'} (spare {d.spare:+.2f} s): {d.reason}"
            if d.kind == "conflict":
                log.error(line)
            else:
                log.info(line)

    def _health(self, crops: int, bad: list, why: str, dt: float) -> None:
        counts = {f"crops_{name}": len(self.scheduler.assigned(name)) for name in self.outputs}
        values = dict(
            frames=self.frames,
            crops=crops,
            known=len(self.scheduler.crops),
            **counts,
            decisions=len(self.scheduler.decisions),
            processing_ms=dt * 1e3,
        )
        if bad:
            self.rejected += len(bad)
            self.diag.error(
                "crops with a non-finite position ignored", ids=",".join(map(str, bad)), rejected=self.rejected
            )
        elif why:
            self.diag.warn(f"{why}: no assignment made or changed", **values)
        else:
            self.diag.ok("scheduling", **values)


def main(args=None) -> int:
    return spin_node(CropSchedulerNode, args, config=CropSchedulerConfig)


if __name__ == "__main__":
    sys.exit(main())
