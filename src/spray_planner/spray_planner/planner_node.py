"""The planner node: features, crops, platform velocity and joint states in; camera twist, nozzle, plan out.

A thin shell over `spray_task.SprayTask` (the state machine) and `servo.VisualServo` (the improved potential field
with IBVS, or the baseline, by the parameter `method`). It answers every eye-in-hand frame: one twist on
/servo/twist_cmd stamped with that image's stamp (so the simulator's lockstep and the latency measurement can match
it), one nozzle command, one task state. The nozzle closes when the features stop coming: while it is open the
planner refreshes the nozzle command every 10 ms as long as the last valid features are at most
`features_timeout` old, so the valve's own 50 ms deadman closes it only when the planner itself stops.

Every input is checked before it is used: no stamp later than the clock plus `future_stamp_tolerance` (crops,
platform velocity, joint states, features), features at most `max_features_age` old (older ones answer a frame
the arm has left: not planned on, counted, nothing published for them, so nothing acknowledges them), every
feature field finite and possible for the camera (`FeatureObservation.check`). A planning error aborts the crop
(`SprayTask.fail`): zero twist, nozzle closed, the next crop next.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Bool

from spray_core.arm_model import ACTIVE_JOINTS, ArmModel
from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import (
    JointStateReader,
    array_to_twist_stamped,
    camera_info_to_camera,
    stamp_to_sec,
)
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import CropArray, MomentFeatures, SprayTaskState

from .arm_bridge import ArmOnRobot
from .config import PlannerConfig
from .spray_task import FeatureObservation, SprayTask
from .teach import spray_pose_from_file

NODE_NAME = "planner"


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "planner")
        self.config = declare_config(self, PlannerConfig)
        self.p = Params(to_values(self.config))  # the same values by parameter name
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        p = self.p
        self.geometry = RobotGeometry.load(p.robot_geometry or None)
        # its arm: on a robot of several arms, the one its namespace names (/arm_rear/planner: arm_rear), whose
        # crops come from the crop scheduler, complete (a crop missing from them went to another arm)
        several = len(self.geometry.arms) > 1
        self.arm = self.geometry.arm(self.get_namespace().strip("/").split("/")[-1] if several else "")
        self.crops_complete = several
        self.camera_frame = topics.arm_frame(self.arm.frame_prefix, topics.HAND_CAMERA_OPTICAL)  # its twists' frame
        self.robot_arm = ArmOnRobot(ArmModel(), self.arm.base_from_arm)
        self.task_config = self.config.task
        try:  # a bad file refuses the start (exit 2), said on /diagnostics too
            self.pose = spray_pose_from_file(p.taught_s_star_file)
        except InvalidInputError as exc:
            self.diag.error(str(exc))
            raise
        if p.taught_s_star_file:
            self.get_logger().info(
                f"taught s* from {p.taught_s_star_file}: spray height {self.pose.height_factor:.3f} d, nozzle at "
                f"({self.pose.nozzle_xy[0] * 1e3:+.1f}, {self.pose.nozzle_xy[1] * 1e3:+.1f}) mm in the camera frame"
            )
        self.task: SprayTask | None = None  # made when the hand camera's intrinsics and the joints are known
        self.camera = None
        self.q = None
        self.qd = np.zeros(4)
        self.q_stamp: float | None = None  # s, the stamp of the joint state q came from
        self.v_platform = np.zeros(3)
        self.v_platform_stamp = None
        self.last_features_time = None  # node clock (sim time in lockstep: a paused simulator is no outage)
        self.last_valid_features_time = None  # ... of the last features the nozzle could be open on
        self.nozzle_open = False
        self.late_features = 0
        self.rejected_inputs = 0
        self._to_twist: deque = deque(maxlen=60)  # s from each frame to its twist leaving this node
        self._effect_delay: float | None = None  # s, the driver's measured command -> effect delay

        self.joint_reader = JointStateReader(ACTIVE_JOINTS)
        self.pub_twist = self.create_publisher(TwistStamped, topics.TWIST_CMD, qos.COMMAND_QOS)
        self.pub_nozzle = self.create_publisher(Bool, topics.NOZZLE, qos.COMMAND_QOS)
        self.pub_state = self.create_publisher(SprayTaskState, topics.TASK_STATE, qos.EVENT_QOS)
        self.pub_path = self.create_publisher(Path, topics.PATH, qos.PATH_QOS)
        self.pub_waypoints = self.create_publisher(PolygonStamped, topics.IMAGE_WAYPOINTS, qos.PATH_QOS)
        self._next_plan_preview = -float("inf")
        self.create_subscription(MomentFeatures, topics.FEATURES, self.on_features, qos.LATEST_QOS)
        self.create_subscription(CropArray, topics.ARM_CROPS, self.on_crops, qos.COMMAND_QOS)
        self.create_subscription(
            TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, self.on_velocity, qos.COMMAND_QOS
        )
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_joints, qos.SENSOR_QOS)
        self.create_subscription(CameraInfo, topics.HAND_INFO, self.on_camera_info, qos.SENSOR_QOS)
        self.create_subscription(DiagnosticStatus, topics.DRIVER_STATUS, self.on_driver_status, qos.COMMAND_QOS)
        self.create_timer(0.01, self.watchdog)
        self.get_logger().info(f"planner up: method={p.method}")

    # ------------------------------------------------------------------------------------------------ inputs
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _future(self, what: str, stamp_s: float) -> bool:
        """True (reported, counted) when `stamp_s` lies later than the clock allows: the message is dropped."""
        now = self._now_s()
        if stamp_s <= now + self.p.future_stamp_tolerance:
            return False
        self.rejected_inputs += 1
        self.diag.error(
            f"{what} rejected: stamp {stamp_s:.3f} s lies in the future (clock {now:.3f} s)",
            rejected=self.rejected_inputs,
        )
        return True

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            camera = camera_info_to_camera(msg)
        except (InvalidInputError, ValueError) as exc:
            self.diag.error(f"bad hand camera_info: {exc}")
            return
        if self.camera != camera:
            self.camera = camera
            self.task = None  # rebuilt with the new intrinsics

    def on_joints(self, msg: JointState) -> None:
        try:
            q, qd = self.joint_reader.read(msg)
        except InvalidInputError as exc:
            self.diag.error(f"joint state ignored: {exc}")
            return
        qd = np.zeros(4) if qd is None else qd
        stamp = stamp_to_sec(msg.header.stamp)
        if self._future("joint state", stamp):
            return
        self.q, self.qd, self.q_stamp = q, qd, stamp

    def on_velocity(self, msg: TwistWithCovarianceStamped) -> None:
        v = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z])
        if not np.all(np.isfinite(v)):
            self.diag.error("non-finite platform velocity ignored")
            return
        if self._future("platform velocity", stamp_to_sec(msg.header.stamp)):
            return
        self.v_platform, self.v_platform_stamp = v, stamp_to_sec(msg.header.stamp)

    def on_driver_status(self, msg: DiagnosticStatus) -> None:
        """The driver's measured command -> effect delay: the second part of the frame -> effect latency."""
        values = {kv.key: kv.value for kv in msg.values}
        if values.get("effect_delay_measured") != "True":
            return
        try:
            delay = float(values["effect_delay_ms"]) * 1e-3
        except (KeyError, ValueError):
            return
        if np.isfinite(delay) and 0.0 <= delay < 1.0:
            self._effect_delay = delay

    def _update_latency(self) -> None:
        if self.task is not None and self._effect_delay is not None and self._to_twist:
            self.task.measured_latency = float(np.median(self._to_twist)) + self._effect_delay

    def on_crops(self, msg: CropArray) -> None:
        if self._future("crops", stamp_to_sec(msg.header.stamp)):
            return
        if self.task is None:
            self._pending_crops = msg
            return
        self.task.update_crops(
            [(c.id, (c.position.x, c.position.y, c.position.z), c.diameter) for c in msg.crops],
            stamp_to_sec(msg.header.stamp),
            complete=self.crops_complete,
        )

    def _ensure_task(self) -> bool:
        if self.task is not None:
            return True
        if self.camera is None or self.q is None:
            return False
        pf = self.config.field_params(self.camera)
        self.task = SprayTask(
            self.task_config,
            self.robot_arm,
            self.camera,
            pf,
            tool_yaw=self.robot_arm.tool_yaw_in_arm(self.q),
            pose=self.pose,
        )
        pending = getattr(self, "_pending_crops", None)
        if pending is not None:
            self.on_crops(pending)
        return True

    # --------------------------------------------------------------------------------------------- the frame
    def on_features(self, msg: MomentFeatures) -> None:
        t0 = time.perf_counter()
        stamp = msg.header.stamp
        t = stamp_to_sec(stamp)
        if self._future("features", t):
            return  # its stamp must not travel on: nothing answers it
        age = self._now_s() - t
        if age > self.p.max_features_age:  # a frame the arm has left (a stall, a queue): not planned on
            self.late_features += 1
            self.diag.warn(
                f"features late: they answer a frame {age * 1e3:.0f} ms old (bound "
                f"{self.p.max_features_age * 1e3:.0f} ms); not planned on",
                late=self.late_features,
            )
            return
        self.last_features_time = self.get_clock().now()
        if not self._ensure_task():
            self.diag.warn("waiting for hand camera_info and joint states")
            self._publish(stamp, np.zeros(3), False)
            return
        # checked by the task (FeatureObservation.check): a bad field is reported below and never planned on
        obs = FeatureObservation(
            t, int(msg.status), np.array([msg.xg, msg.yg, msg.size]), float(msg.enclosing_diameter)
        )
        J = self.robot_arm.arm.reduced_camera_jacobian(self.q, reference="camera")
        v_cam = (J @ self.qd)[:3]
        errors = self.task.input_errors
        try:
            d = self.task.step(t, obs, self.q, self.v_platform, v_cam, q_stamp=self.q_stamp)
        except (InvalidInputError, ValueError) as exc:
            self.diag.error(f"planning failed: {exc}; crop aborted, nozzle closed")
            d = self.task.fail(t, str(exc))
        if self.task.input_errors > errors:
            self.diag.error(f"features rejected: {self.task.last_input_error}", rejected=self.task.input_errors)
        elif obs is not None and obs.status == MomentFeatures.STATUS_OK:
            self.last_valid_features_time = self.last_features_time
        self._publish(stamp, d.twist, d.nozzle_open)  # first: the driver waits for it
        self._to_twist.append(max(0.0, self._now_s() - t))
        self._update_latency()
        for state, reason, crop_id in d.events:
            self.get_logger().info(f"[{state}] crop {crop_id}: {reason}")
        self._publish_state(stamp, d)
        if d.replanned and d.plan is not None and self._wants_plan(t):
            self._publish_plan(stamp, d.plan)
        self.diag.ok(
            "planning",
            state=d.state,
            crop=d.crop_id,
            ms=(time.perf_counter() - t0) * 1e3,
            latency_ms=self.task.latency * 1e3,
            # the cameras' exposure -> stamp delays as the task uses them (estimated unless held; image_delay.py)
            hand_image_delay_ms=self.task.image_delays[0] * 1e3,
            scene_image_delay_ms=self.task.image_delays[1] * 1e3,
            late_features=self.late_features,
        )

    def _publish(self, stamp, twist, nozzle_open: bool) -> None:
        v = np.zeros(6)
        v[: min(3, len(twist))] = np.asarray(twist)[:3]
        if len(twist) > 3:
            v[5] = twist[3]
        self.pub_twist.publish(array_to_twist_stamped(v, stamp, self.camera_frame))
        self.pub_nozzle.publish(Bool(data=bool(nozzle_open)))
        self.nozzle_open = bool(nozzle_open)

    def _publish_state(self, stamp, d) -> None:
        """The frame's task state; a state the step passed through on the way (an ABORT, a skip) goes out first,
        so the audit (and the crop scheduler, which re-assigns a crop an arm gave up) sees every decision."""
        passed = [(state, reason, crop_id, False) for state, reason, crop_id in d.events[:-1]]
        for state, reason, crop_id, nozzle_open in [*passed, (d.state, d.reason, d.crop_id, d.nozzle_open)]:
            msg = SprayTaskState(state=str(state), reason=reason, crop_id=int(crop_id), nozzle_open=bool(nozzle_open))
            msg.header.stamp = stamp
            msg.header.frame_id = topics.BASE_LINK
            self.pub_state.publish(msg)

    def _wants_plan(self, t: float) -> bool:
        """Whether a new plan (frame time t) is published: someone listens, and the last one is at least
        plan_preview_period old (the preview costs ~1 ms a step, on the control chain's thread)."""
        if self.pub_path.get_subscription_count() + self.pub_waypoints.get_subscription_count() == 0:
            return False
        period = self.p.plan_preview_period
        if self._next_plan_preview - 2 * period < t < self._next_plan_preview:  # (earlier: the clock went back)
            return False
        self._next_plan_preview = t + self.p.plan_preview_period
        return True

    def _publish_plan(self, stamp, plan) -> None:
        """The planned camera path in base_link (relative plan + the crop's predicted motion) and s_k*: the first
        `plan_preview_steps` of it (or all, if it ends sooner)."""
        plan.extend(self.p.plan_preview_steps + 1)
        T0 = self.robot_arm.camera_in_base(self.q)
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, topics.BASE_LINK
        n = self.p.plan_preview_steps + 1
        for k, disp in enumerate(plan.displacements[:n]):
            p = T0[:3, 3] + T0[:3, :3] @ disp[:3] - self.v_platform * (k * self.p.visual_period)
            pose = PoseStamped()
            pose.header = path.header
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, p)
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        self.pub_path.publish(path)
        wp = PolygonStamped()
        wp.header.stamp, wp.header.frame_id = stamp, self.camera_frame
        wp.polygon.points = [Point32(x=float(s[0]), y=float(s[1]), z=float(s[2])) for s in plan.waypoints[:n]]
        self.pub_waypoints.publish(wp)

    # ------------------------------------------------------------------------------------------------ safety
    def watchdog(self) -> None:
        """While the nozzle is open: refresh it while the valid features are fresh (the valve's deadman is 50 ms,
        the frames come every 33 ms), close it when they stop."""
        if not self.nozzle_open or self.last_valid_features_time is None:
            return
        age = (self.get_clock().now() - self.last_valid_features_time).nanoseconds * 1e-9
        if age > self.p.features_timeout:
            self.pub_nozzle.publish(Bool(data=False))
            self.nozzle_open = False
            self.diag.error("features stopped: nozzle closed", age_s=age)
        else:
            self.pub_nozzle.publish(Bool(data=True))

    def on_shutdown(self) -> None:
        self.pub_nozzle.publish(Bool(data=False))
        self.pub_twist.publish(array_to_twist_stamped(np.zeros(6), self.get_clock().now().to_msg(), self.camera_frame))


def main(args=None) -> int:
    return spin_node(PlannerNode, args, config=PlannerConfig)


if __name__ == "__main__":
    sys.exit(main())
