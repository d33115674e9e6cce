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
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import array_to_twist_stamped, camera_info_to_camera, stamp_to_sec
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import ParamSpec, check_unknown_parameters, declare_parameters
from spray_interfaces.msg import CropArray, MomentFeatures, SprayTaskState

from .arm_bridge import ArmOnRobot
from .potential_field import PotentialFieldParams
from .servo import METHODS
from .spray_task import FeatureObservation, SprayTask, TaskConfig

NODE_NAME = "planner"
IMAGE_WAYPOINTS = "/planner/image_waypoints"  # geometry_msgs/PolygonStamped: (u, v, s3) px per planned step

_T, _P = TaskConfig(), PotentialFieldParams()
PARAMS = [
    ParamSpec("method", _T.method, "potential_field (the paper's method) or baseline (ref. [6])", choices=METHODS),
    ParamSpec("servo_gain", _T.servo_gain, "IBVS gain λ, 1/s", range=(0.1, 30.0)),
    ParamSpec("visual_period", _P.period, "eye-in-hand frame period, s", range=(0.005, 0.2)),
    ParamSpec("alpha1", _P.alpha1, "position attraction α1 (eq. 7), fraction per step", range=(0.01, 1.0)),
    ParamSpec("alpha2", _P.alpha2, "velocity attraction α2 (eq. 8), s", range=(0.0, 1.0)),
    ParamSpec("beta", _P.beta, "field-of-view repulsion scale β (eq. 14)", range=(0.0, 100.0)),
    ParamSpec("gamma", _P.gamma, "joint-limit repulsion scale γ (eq. 14)", range=(0.0, 100.0)),
    ParamSpec("fov_margin", 60.0, "field-of-view region: this far inside the image border, px", range=(0.0, 200.0)),
    ParamSpec("fov_band", 60.0, "field-of-view influence distance d (eq. 10), px", range=(1.0, 300.0)),
    ParamSpec("joint_band", _P.joint_band, "joint-limit influence distance θ (eq. 12), rad", range=(0.01, 1.0)),
    ParamSpec("step_max", _P.step_max, "longest planned step ε_max (eq. 15), m", range=(0.001, 0.1)),
    ParamSpec("spray_duration", _T.spray_duration, "nozzle open time per crop, s", range=(0.05, 5.0)),
    ParamSpec("target_timeout", _T.target_timeout, "time allowed to converge, s", range=(0.1, 30.0)),
    ParamSpec("lost_timeout", _T.lost_timeout, "time without valid features before the target is lost, s",
              range=(0.0, 5.0)),
    ParamSpec("converge_px", _T.converge_px, "centroid error to start spraying, px", range=(0.1, 100.0)),
    ParamSpec("converge_size", _T.converge_size, "relative size error to start spraying", range=(0.001, 0.5)),
    ParamSpec("min_window_time", _T.min_window_time, "a crop must stay reachable this long to be started, s",
              range=(0.0, 10.0)),
    ParamSpec("acquire_deadline", _T.acquire_deadline,
              "a crop not in view with less than this left in the reachable window is skipped, s (0: off)",
              range=(0.0, 10.0)),
    ParamSpec("adapt_gain", _T.adapt_gain, "adaptation gain of the crop velocity estimate, 1/s² (0: off)",
              range=(0.0, 500.0)),
    ParamSpec("speed_filter", _T.speed_filter,
              "time constant of the hand camera's crop speed estimate, s (0: the scene camera's speed)",
              range=(0.0, 10.0)),
    ParamSpec("converge_px_hurried", _T.converge_px_hurried,
              "centroid error to start spraying once the crop has less than hurry_time + the spray left, px "
              "(0: converge_px always)", range=(0.0, 100.0)),
    ParamSpec("hurry_time", _T.hurry_time, "see converge_px_hurried, s", range=(0.0, 10.0)),
    ParamSpec("converge_frames", _T.converge_frames, "consecutive frames within the tolerances to spray",
              range=(1, 30)),
    ParamSpec("converge_rate_px", _T.converge_rate_px,
              "... with the centroid moving less than this per frame, px (0: not checked)", range=(0.0, 100.0)),
    ParamSpec("rendezvous", _T.rendezvous,
              "pre-position by a time-optimal rendezvous with the crop (false: park and wait for it)"),
    ParamSpec("rendezvous_accel", _T.rendezvous_accel, "braking of the rendezvous, m/s²", range=(0.1, 10.0)),
    ParamSpec("rendezvous_gain", _T.rendezvous_gain, "linear zone of the rendezvous near its aim, 1/s",
              range=(0.1, 50.0)),
    ParamSpec("latency", _T.latency,
              "s from a frame to its command taking effect; the rendezvous predicts the nozzle that far (0: off)",
              range=(0.0, 1.0)),
    ParamSpec("joint_margin", _T.joint_margin, "reachable window: joints this far inside their range, rad",
              range=(0.0, 0.5)),
    ParamSpec("preposition_gain", _T.preposition_gain, "pre-positioning P gain, 1/s", range=(0.1, 50.0)),
    ParamSpec("preposition_speed", _T.preposition_speed, "pre-positioning speed bound, m/s", range=(0.01, 2.0)),
    ParamSpec("hand_diameter_weight", _T.hand_diameter_weight,
              "weight of the eye-in-hand camera's leaf diameter against the scene camera's in s* (0: scene only)",
              range=(0.0, 1.0)),
    ParamSpec("default_diameter", _T.default_diameter, "leaf diameter when the scene camera gives none, m",
              range=(0.005, 0.5)),
    ParamSpec("plan_preview_steps", 15,
              "steps of each new plan published on the plan topics (computed after the twist is sent; the servo "
              "itself computes a plan only as far as it reads it)", range=(1, 200)),
    ParamSpec("features_timeout", 2.0 / 30.0, "no valid features for this long closes the nozzle, s",
              range=(0.01, 5.0)),
    ParamSpec("max_features_age", 2.0 / 30.0, "features answering an older frame are not planned on, s",
              range=(0.001, 10.0)),
    ParamSpec("future_stamp_tolerance", 0.05,
              "s a stamp may lie ahead of the node clock before the message is rejected", range=(0.0, 10.0)),
    ParamSpec("measure_latency", _T.measure_latency,
              "use the measured frame -> effect latency (this node's frame -> twist time plus the driver's measured "
              "command -> effect delay, from /arm/driver_status) for the rendezvous' prediction; `latency` until then"),
    ParamSpec("robot_geometry", "", "robot.yaml to use (empty: spray_core's)"),
]


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "planner")
        self.p = declare_parameters(self, PARAMS)
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        p = self.p
        self.geometry = RobotGeometry.load(p.robot_geometry or None)
        self.robot_arm = ArmOnRobot(ArmModel(), self.geometry.base_from_arm)
        self.task_config = TaskConfig(
            method=p.method, servo_gain=p.servo_gain, spray_duration=p.spray_duration,
            target_timeout=p.target_timeout, lost_timeout=p.lost_timeout, converge_px=p.converge_px,
            converge_size=p.converge_size, min_window_time=p.min_window_time, joint_margin=p.joint_margin,
            preposition_gain=p.preposition_gain, preposition_speed=p.preposition_speed,
            default_diameter=p.default_diameter, acquire_deadline=p.acquire_deadline, adapt_gain=p.adapt_gain,
            speed_filter=p.speed_filter, converge_px_hurried=p.converge_px_hurried, hurry_time=p.hurry_time,
            converge_frames=p.converge_frames, converge_rate_px=p.converge_rate_px, rendezvous=p.rendezvous,
            rendezvous_accel=p.rendezvous_accel, rendezvous_gain=p.rendezvous_gain, latency=p.latency,
            hand_diameter_weight=p.hand_diameter_weight, measure_latency=p.measure_latency)
        self.task: SprayTask | None = None  # made when the hand camera's intrinsics and the joints are known
        self.camera = None
        self.q = None
        self.qd = np.zeros(4)
        self.v_platform = np.zeros(3)
        self.v_platform_stamp = None
        self.last_features_time = None  # node clock (sim time in lockstep: a paused simulator is no outage)
        self.last_valid_features_time = None  # ... of the last features the nozzle could be open on
        self.nozzle_open = False
        self.late_features = 0
        self.rejected_inputs = 0
        self._to_twist: deque = deque(maxlen=60)  # s from each frame to its twist leaving this node
        self._effect_delay: float | None = None  # s, the driver's measured command -> effect delay

        self.pub_twist = self.create_publisher(TwistStamped, topics.TWIST_CMD, qos.COMMAND_QOS)
        self.pub_nozzle = self.create_publisher(Bool, topics.NOZZLE, qos.COMMAND_QOS)
        self.pub_state = self.create_publisher(SprayTaskState, topics.TASK_STATE, qos.STATE_QOS)
        self.pub_path = self.create_publisher(Path, topics.PATH, qos.PATH_QOS)
        self.pub_waypoints = self.create_publisher(PolygonStamped, IMAGE_WAYPOINTS, qos.PATH_QOS)
        self.create_subscription(MomentFeatures, topics.FEATURES, self.on_features, qos.LATEST_QOS)
        self.create_subscription(CropArray, topics.CROPS, self.on_crops, qos.COMMAND_QOS)
        self.create_subscription(TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, self.on_velocity,
                                 qos.COMMAND_QOS)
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
        self.diag.error(f"{what} rejected: stamp {stamp_s:.3f} s lies in the future (clock {now:.3f} s)",
                        rejected=self.rejected_inputs)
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
            idx = [list(msg.name).index(n) for n in ACTIVE_JOINTS]
            q = np.array([msg.position[i] for i in idx], dtype=float)
            qd = np.array([msg.velocity[i] for i in idx], dtype=float) if len(msg.velocity) == len(msg.name) \
                else np.zeros(4)
        except (ValueError, IndexError):
            self.diag.error("joint_states without the arm's joints", names=list(msg.name))
            return
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self.diag.error("non-finite joint state ignored")
            return
        stamp = stamp_to_sec(msg.header.stamp)
        if self._future("joint state", stamp):
            return
        self.q, self.qd = q, qd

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
            stamp_to_sec(msg.header.stamp))

    def _ensure_task(self) -> bool:
        if self.task is not None:
            return True
        if self.camera is None or self.q is None:
            return False
        pf = PotentialFieldParams(
            period=self.p.visual_period, alpha1=self.p.alpha1, alpha2=self.p.alpha2, beta=self.p.beta,
            gamma=self.p.gamma, joint_band=self.p.joint_band, step_max=self.p.step_max, dof=3,
            fov_band=self.p.fov_band,
            fov_region=(self.p.fov_margin, self.camera.width - 1 - self.p.fov_margin,
                        self.p.fov_margin, self.camera.height - 1 - self.p.fov_margin))
        self.task = SprayTask(self.task_config, self.robot_arm, self.camera, pf,
                              tool_yaw=self.robot_arm.tool_yaw_in_arm(self.q))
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
            self.diag.warn(f"features late: they answer a frame {age * 1e3:.0f} ms old (bound "
                           f"{self.p.max_features_age * 1e3:.0f} ms); not planned on", late=self.late_features)
            return
        self.last_features_time = self.get_clock().now()
        if not self._ensure_task():
            self.diag.warn("waiting for hand camera_info and joint states")
            self._publish(stamp, np.zeros(3), False)
            return
        # checked by the task (FeatureObservation.check): a bad field is reported below and never planned on
        obs = FeatureObservation(t, int(msg.status), np.array([msg.xg, msg.yg, msg.size]),
                                 float(msg.enclosing_diameter))
        J = self.robot_arm.arm.reduced_camera_jacobian(self.q, reference="camera")
        v_cam = (J @ self.qd)[:3]
        errors = self.task.input_errors
        try:
            d = self.task.step(t, obs, self.q, self.v_platform, v_cam)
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
        if d.replanned and d.plan is not None:
            self._publish_plan(stamp, d.plan)
        self.diag.ok("planning", state=d.state, crop=d.crop_id, ms=(time.perf_counter() - t0) * 1e3,
                     latency_ms=self.task.latency * 1e3, late_features=self.late_features)

    def _publish(self, stamp, twist, nozzle_open: bool) -> None:
        v = np.zeros(6)
        v[: min(3, len(twist))] = np.asarray(twist)[:3]
        if len(twist) > 3:
            v[5] = twist[3]
        self.pub_twist.publish(array_to_twist_stamped(v, stamp, topics.HAND_CAMERA_OPTICAL))
        self.pub_nozzle.publish(Bool(data=bool(nozzle_open)))
        self.nozzle_open = bool(nozzle_open)

    def _publish_state(self, stamp, d) -> None:
        msg = SprayTaskState(state=d.state, reason=d.reason, crop_id=int(d.crop_id), nozzle_open=d.nozzle_open)
        msg.header.stamp = stamp
        msg.header.frame_id = topics.BASE_LINK
        self.pub_state.publish(msg)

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
        wp.header.stamp, wp.header.frame_id = stamp, topics.HAND_CAMERA_OPTICAL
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
        self.pub_twist.publish(array_to_twist_stamped(np.zeros(6), self.get_clock().now().to_msg(),
                                                      topics.HAND_CAMERA_OPTICAL))


def main(args=None) -> None:
    spin_node(PlannerNode, args)


if __name__ == "__main__":
    main()
