"""The arm velocity driver node (console script `velocity_driver`): /servo/twist_cmd + /joint_states -> backend.

Subscribes `/servo/twist_cmd` (geometry_msgs/TwistStamped, frame hand_camera_optical or empty) and `/joint_states`
(sensor_msgs/JointState, the ACTIVE_JOINTS positions, by name); sends joint velocity commands through a backend
(`sim`: sensor_msgs/JointState on `/arm/joint_velocity_cmd`, names = ACTIVE_JOINTS, velocity field, header.stamp =
the stamp of the twist the command answers; `ros2_control`: std_msgs/Float64MultiArray for a
JointGroupVelocityController, `ros2_control_backend.py`). Publishes `/arm/driver_status`
(diagnostic_msgs/DiagnosticStatus: level, message = the DriverStatus name, key/values) and `/diagnostics`. The
logic is in `velocity_filter.py`.

When commands go out
--------------------
* On every twist, at once (accepted or rejected): the simulator's lockstep waits for a command stamped with the
  frame the twist answers, and in realtime this removes up to one control period of latency.
* On the control timer (`control_rate`, node clock), stamped with the last twist's stamp, also while STALE (the
  watchdog's deceleration to zero). With `use_sim_time: true` the timer sends commands only while the command is
  not fresh (STALE, HALTED): see Clocks.
* Nothing before the first twist (a command stamped 0 would acknowledge the simulator's first frame before the
  planner answered it); the backend's own timeout holds the arm until then.
* On SIGINT/SIGTERM: one zero command (stamp of the last twist), waited for until acknowledged (<= 1 s), then exit.

Clocks (the watchdog and the rate limits use the node clock and the receipt times of the messages)
----------------------------------------------------------------------------------------------------
* Realtime (`use_sim_time: false`): wall-clock ROS time. A twist older than `command_timeout` (0.05 s; MoveIt
  Servo uses 0.1 s) or joint states older than `joint_state_timeout` trip the watchdog; with a 30 Hz camera the
  planner's answers come every ~33 ms.
* Lockstep (`use_sim_time: true`, the simulator publishes /clock): sim time stands still while the simulator
  waits for the answer to a frame, so a slow planner does not trip the watchdog; only sim time passing without a
  twist does (a frame the planner did not answer). The twist answering the frame stamped t arrives at sim time t
  and its command goes out at once. The simulator keys a command by its stamp (it acts at stamp + frame period
  + latency) and computes the next frame period as soon as it has the answer, so further commands with the same
  stamp would arrive after it integrated past their effective time (measured: 174 of 336 commands "late" in a
  4 s lockstep run when the timer also published) and act at a wall-clock-dependent moment. Hence, under sim
  time, while the twist is fresh only the answers go out, one per frame, each stepping the acceleration limit
  by the sim time since the previous answer (one frame period); the timer (which fires as /clock advances)
  only runs the watchdog and, once the command is stale, sends the deceleration to zero.
"""

from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import to_values
from spray_core.errors import InvalidInputError, StaleInputError
from spray_core.ros import qos, topics
from spray_core.ros.conversions import JointStateReader, stamp_to_ns
from spray_core.ros.diagnostics import DiagnosticsReporter, format_value
from spray_core.ros.node import spin_node
from spray_core.ros.params import ParameterError, Params, check_unknown_parameters, declare_config

from .config import DriverNodeConfig
from .ros2_control_backend import Ros2ControlBackend
from .serial_backend import SerialBackend
from .sim_backend import SimBackend
from .velocity_filter import DriverOutput, DriverStatus, VelocityDriver

NODE_NAME = "velocity_driver"
# by the names of config.BACKENDS (the parameter's choices)
BACKENDS = {"sim": SimBackend, "ros2_control": Ros2ControlBackend, "serial": SerialBackend}

LEVELS = {
    DriverStatus.OK: DiagnosticStatus.OK,
    DriverStatus.DECELERATING_LIMIT: DiagnosticStatus.WARN,
    DriverStatus.DECELERATING_SINGULARITY: DiagnosticStatus.WARN,
    DriverStatus.STALE: DiagnosticStatus.STALE,
    DriverStatus.LATE: DiagnosticStatus.WARN,
    DriverStatus.HALTED: DiagnosticStatus.ERROR,
}

URGENT = (DriverStatus.STALE, DriverStatus.LATE, DriverStatus.HALTED)  # the arm is being stopped: said at once


def _percentile_ms(values, q) -> float:
    return float(np.percentile(values, q) * 1e3) if values else float("nan")


def make_backend(name: str, node):
    if name not in BACKENDS:
        raise ParameterError(f"unknown backend {name!r}: one of {sorted(BACKENDS)}")
    return BACKENDS[name](node)


class VelocityDriverNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, DriverNodeConfig)
        self.p = p = Params(to_values(self.config))  # the same values by parameter name
        # The status; /arm/driver_status has every change.
        self.diag = DiagnosticsReporter(self, "driver", min_interval=5.0)
        self.diag_twist = DiagnosticsReporter(self, "twist input", publisher=self.diag.publisher)
        self.diag_js = DiagnosticsReporter(self, "joint state input", publisher=self.diag.publisher)
        check_unknown_parameters(self, p.names(), diagnostics=self.diag)
        # its arm's frames: the last name of its namespace as prefix (/arm_rear: arm_rear/hand_camera_optical)
        arm = self.get_namespace().strip("/").rsplit("/", 1)[-1]
        self.core = VelocityDriver(self.config.driver, frame_prefix=f"{arm}/" if arm else "")
        self.joint_reader = JointStateReader(ACTIVE_JOINTS)
        self.backend = make_backend(p.backend, self)
        self.status_pub = self.create_publisher(DiagnosticStatus, topics.DRIVER_STATUS, qos.COMMAND_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_joint_state, qos.SENSOR_QOS)
        self.create_subscription(TwistStamped, topics.TWIST_CMD, self.on_twist, qos.LATEST_QOS)
        self.timer = self.create_timer(1.0 / p.control_rate, self.on_timer)
        self._status_period = 1.0 / p.status_rate
        self._answer_only = bool(self.get_parameter("use_sim_time").value)
        self._last_status: DriverStatus | None = None
        self._last_status_t = -float("inf")
        self._next_status_t = -float("inf")
        self.last_output: DriverOutput | None = None
        self.get_logger().info(
            f"velocity driver: {topics.TWIST_CMD} + {topics.JOINT_STATES} -> backend {p.backend!r} at "
            f"{p.control_rate:g} Hz, command timeout {p.command_timeout:g} s, "
            f"use_sim_time {self.get_parameter('use_sim_time').value}"
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------------------------------- inputs
    def on_joint_state(self, msg: JointState) -> None:
        try:
            try:
                q, qd = self.joint_reader.read(msg)
            except InvalidInputError:
                self.core.rejected_joint_states += 1
                raise
            self.core.set_joint_state(self._now(), q, stamp=stamp_to_ns(msg.header.stamp) * 1e-9, qd=qd)
        except InvalidInputError as exc:  # counted by the core or above
            self.diag_js.error(
                f"joint state rejected: {exc}", topic=topics.JOINT_STATES, rejected=self.core.rejected_joint_states
            )

    def on_twist(self, msg: TwistStamped) -> None:
        t = msg.twist
        raw = [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]
        try:
            self.core.set_twist(self._now(), raw, msg.header.frame_id, stamp_to_ns(msg.header.stamp))
        except StaleInputError as exc:  # well formed but too old: counted, not executed, not answered
            self.diag_twist.warn(
                str(exc), topic=topics.TWIST_CMD, late=self.core.late_twists, accepted=self.core.accepted_twists
            )
            return
        except InvalidInputError as exc:
            self.diag_twist.error(
                f"twist rejected: {exc}",
                topic=topics.TWIST_CMD,
                rejected=self.core.rejected_twists,
                accepted=self.core.accepted_twists,
            )
        else:
            if self.core.ignored_angular:
                self.diag_twist.warn(
                    "twist has wx/wy: ignored (the tool stays level; only vx, vy, vz, wz act)",
                    wx=t.angular.x,
                    wy=t.angular.y,
                )
        self._control()  # answer every twist at once (lockstep acknowledgement, latency)

    def on_timer(self) -> None:
        if self._answer_only and not self.core.stale_reason(self._now()):
            return  # sim time and a fresh twist: only the answers to twists go out (module docstring)
        self._control()

    # ------------------------------------------------------------------------------------------- output
    def _control(self) -> None:
        now = self._now()
        out = self.core.step(now)
        self.last_output = out
        if out.stamp_ns is not None:  # re-checked at the send: the step may have been held up
            self.backend.send(out.stamp_ns, ACTIVE_JOINTS, self.core.at_sending(self._now()))
        # the status: at status_rate, at once when the arm is being stopped (STALE, LATE, HALTED), and on any other
        # change at most every 50 ms (OK and DECELERATING_LIMIT may alternate at the control rate near a limit)
        changed = out.status != self._last_status
        if (
            (changed and (out.status in URGENT or now >= self._last_status_t + 0.05))
            or now >= self._next_status_t
            or now < self._next_status_t - 1.0
        ):
            self._publish_status(out)
            self._last_status, self._last_status_t = out.status, now
            self._next_status_t = now + self._status_period

    def _publish_status(self, out: DriverOutput) -> None:
        values = {
            "reason": out.reason,
            "min_singular_value": out.min_singular_value,
            "damping": out.damping,
            "limit_scale": out.limit_scale,
            "stale_age": out.twist_age,
            "joint_state_age": out.joint_state_age,
            "stamp_ns": -1 if out.stamp_ns is None else out.stamp_ns,
            "qd": "[" + ", ".join(f"{v:.4f}" for v in out.qd) + "]",
            "accepted_twists": self.core.accepted_twists,
            "rejected_twists": self.core.rejected_twists,
            "rejected_joint_states": self.core.rejected_joint_states,
            "limit_overrides": self.core.limit_overrides,
            "late_twists": self.core.late_twists,
            "lost": self.core.lost,
            "non_finite_outputs": self.core.non_finite_outputs,
            "effect_delay_ms": out.effect_delay * 1e3,
            "effect_delay_measured": self.core.delay is not None and self.core.delay.measured,
            "image_to_command_ms_median": _percentile_ms(self.core.image_to_command, 50),
            "image_to_command_ms_p99": _percentile_ms(self.core.image_to_command, 99),
        }
        level = LEVELS[out.status]
        status = DiagnosticStatus(
            level=level,
            name=f"{NODE_NAME}: driver",
            message=out.status.value,
            hardware_id=self.get_fully_qualified_name(),
        )
        status.values = [KeyValue(key=k, value=format_value(v)) for k, v in values.items()]
        self.status_pub.publish(status)
        self.diag.report(level, out.status.value, **values)

    def on_shutdown(self) -> None:
        """The last word before the context goes (main, or a container's spin_nodes): a zero command."""
        self.send_zero()
        self.get_logger().info("stopping: zero velocity sent")

    def send_zero(self) -> None:
        """Zero command (stamp of the last twist), waited for until acknowledged by the subscribers (<= 1 s)."""
        self.core.stop()
        if self.core.stamp_ns is None:
            return
        self.backend.send(self.core.stamp_ns, ACTIVE_JOINTS, np.zeros(len(ACTIVE_JOINTS)))
        publisher = getattr(self.backend, "publisher", None)
        if publisher is not None:
            publisher.wait_for_all_acked(Duration(seconds=1.0))
        self.backend.close()


def main(args=None) -> int:
    # The SingleThreadedExecutor when run alone (as before; in the shipped graph the control container's executor).
    return spin_node(VelocityDriverNode, args, executor_kind="single_threaded", config=DriverNodeConfig)


if __name__ == "__main__":
    sys.exit(main())
