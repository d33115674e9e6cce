"""A stand-in for ros2_control on the graph (controller manager + velocity_controllers/JointGroupVelocityController +
a velocity hardware interface + joint_state_broadcaster), for tests of the driver's `ros2_control` backend on a
machine without ros2_control.

    python tests/integration/ros2_control_standin.py --joints elbow,tool_tilt,waist,wrist_roll,shoulder \
        --hardware-joints tool_tilt,shoulder,wrist_roll,waist,elbow --initial waist=-0.6,shoulder=-1.0

Why here and not in a package: it is a test double of third-party software, not part of the stack. A real arm runs
ros2_control itself (and a dry run without hardware uses ros2_control's mock_components/GenericSystem); shipped,
this would only invite using a fake controller. What it copies (ros2_controllers, Jazzy):

* forward_command_controller: subscribes `<controller>/commands` (std_msgs/Float64MultiArray) with
  rclcpp::SystemDefaultsQoS() (here rclpy's qos_profile_system_default), keeps only the newest message, and at
  every update writes its data[i] into the command interface of joints[i]; a command with non-finite values is
  dropped; a command of the wrong size is an error at each update and nothing is written (the interfaces keep
  their values). Nothing before the first command. No timeout: the last command persists until the next one.
* the hardware (as mock_components/GenericSystem with velocity commands): the velocity state is the command, the
  position integrates it over the update period.
* joint_state_broadcaster: /joint_states (sensor_msgs/JointState, publisher with SystemDefaultsQoS) at the update
  rate, stamped with the update's time, every hardware joint in the hardware's order (`--hardware-joints`, which
  includes the joints no controller of ours claims), position and velocity, effort NaN (no effort interface).

It prints `standin ready` once its publisher and subscription exist, and on stop the counts of what it took.
"""

from __future__ import annotations

import argparse
import math
import sys

from rclpy.node import Node
from rclpy.qos import qos_profile_system_default
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from spray_core.ros.node import spin_node


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _initial(text: str) -> dict[str, float]:
    out = {}
    for item in _names(text):
        name, value = item.split("=")
        out[name.strip()] = float(value)
    return out


class Ros2ControlStandIn(Node):
    def __init__(self, args):
        super().__init__("ros2_control_standin")
        self.joints = _names(args.joints)  # the controller's `joints`, its command order
        self.hardware_joints = _names(args.hardware_joints) or list(self.joints)
        if not set(self.joints) <= set(self.hardware_joints):
            raise SystemExit(f"controller joints {self.joints} not all in the hardware's {self.hardware_joints}")
        start = _initial(args.initial)
        self.position = {j: start.get(j, 0.0) for j in self.hardware_joints}
        self.velocity_command = {j: 0.0 for j in self.hardware_joints}  # the command interfaces
        self.pending: list[float] | None = None  # the controller's realtime buffer: the newest message
        self.received = self.dropped = self.size_errors = self.updates = 0
        self.period = 1.0 / args.rate
        self.create_subscription(Float64MultiArray, args.topic, self.on_command, qos_profile_system_default)
        self.pub = self.create_publisher(JointState, "/joint_states", qos_profile_system_default)
        self.create_timer(self.period, self.update)
        self._last_t: float | None = None
        print("standin ready", flush=True)

    def on_shutdown(self) -> None:
        print(
            f"standin: {self.received} commands received, {self.dropped} dropped (non-finite), "
            f"{self.size_errors} updates with a wrong-size command, {self.updates} updates",
            flush=True,
        )

    def on_command(self, msg: Float64MultiArray) -> None:
        self.received += 1
        if not all(math.isfinite(v) for v in msg.data):
            self.dropped += 1  # "Non-finite value received. Dropping message"
            return
        self.pending = list(msg.data)

    def update(self) -> None:
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        dt = self.period if self._last_t is None else t - self._last_t
        self._last_t = t
        # read(): the hardware integrates the velocity it was commanded over the last period
        for j in self.hardware_joints:
            self.position[j] += self.velocity_command[j] * dt
        # update(): the controller writes the newest command (the last one persists: no timeout)
        if self.pending is not None:
            if len(self.pending) != len(self.joints):
                self.size_errors += 1  # "command size (%zu) does not match number of interfaces (%zu)"
            else:
                for j, v in zip(self.joints, self.pending, strict=True):
                    self.velocity_command[j] = v
        self.updates += 1
        msg = JointState()
        msg.header.stamp = now.to_msg()
        msg.name = list(self.hardware_joints)
        msg.position = [self.position[j] for j in self.hardware_joints]
        msg.velocity = [self.velocity_command[j] for j in self.hardware_joints]
        msg.effort = [math.nan] * len(self.hardware_joints)
        self.pub.publish(msg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--topic", default="/velocity_controller/commands")
    ap.add_argument("--joints", required=True, help="the controller's joints, comma separated, in its order")
    ap.add_argument("--hardware-joints", default="", help="joint_state_broadcaster's order (default: --joints)")
    ap.add_argument("--initial", default="", help="initial positions, name=rad,...")
    ap.add_argument("--rate", type=float, default=125.0, help="Hz of the controller manager's update loop")
    args = ap.parse_args(argv)
    # spin_node as every node: SIGTERM sets a flag instead of shutting the context under a running timer (rclpy's
    # own handler did: "publisher's context is invalid" from the update loop), then the counts are said
    return spin_node(lambda: Ros2ControlStandIn(args), executor_kind="single_threaded")


if __name__ == "__main__":
    sys.exit(main())
