"""The `ros2_control` backend: joint velocity commands for a ros2_control `forward_command_controller` with the
velocity interface (`velocity_controllers/JointGroupVelocityController`).

What goes out: std_msgs/Float64MultiArray on `ros2_control.command_topic` (default /velocity_controller/commands),
`data` in the controller's joint order (`ros2_control.joints`, the controller's own `joints` parameter; the
joints the driver does not drive get 0; `controller_joints.py`), layout empty as the controller ignores it.

QoS: reliable, volatile, keep last 1 (`qos.LATEST_QOS`). The controller subscribes `~/commands` with
rclcpp::SystemDefaultsQoS() (Jazzy: the middleware's default history; ros2_controllers' newer `queue_size`
parameter defaults to keep last 1) and keeps only the newest command in its realtime buffer, so a deeper queue
would only hold commands it overwrites. A reliable writer matches a reliable or a best-effort reader.

What is lost: Float64MultiArray has no header, so the stamp of the twist a command answers does not reach the arm.
The driver does not need it there: its image -> command latency is measured from the twist's stamp on arrival, its
command -> effect delay (`measure_delay`) from its own send times against the velocities of /joint_states (dated
by their stamps, which joint_state_broadcaster sets at the controller manager's read), and its watchdog from the
receipt of twists and the stamps of /joint_states. What needs it is the simulator (its lockstep acknowledgement
and latency model key on /arm/joint_velocity_cmd's stamp), hence `backend: sim` there.

What the controller does when commands stop: forward_command_controller writes the last command it received into
the command interfaces at every update, with no timeout, so a velocity joint keeps moving at the last speed until
the next command (deactivating the controller resets its buffer). The driver's own watchdog is what stops the
arm: it keeps publishing at control_rate while STALE, decelerating to zero, and sends a zero command on SIGTERM;
a driver that dies outright leaves the arm at its last command unless the hardware has a command timeout.
"""

from __future__ import annotations

from std_msgs.msg import Float64MultiArray

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import qos

from .backend import JointVelocityBackend
from .controller_joints import ControllerJointOrder


class Ros2ControlBackend(JointVelocityBackend):
    name = "ros2_control"

    def __init__(self, node, topic: str | None = None, joints=None):
        cfg = node.config.ros2_control
        self.topic = cfg.command_topic if topic is None else topic
        self.order = ControllerJointOrder(cfg.joints if joints is None else joints, ACTIVE_JOINTS)
        self.publisher = node.create_publisher(Float64MultiArray, self.topic, qos.LATEST_QOS)
        self.sent = 0
        node.get_logger().info(
            f"ros2_control backend: Float64MultiArray on {self.topic}, controller joints "
            f"{list(self.order.controller_joints)}"
        )

    def send(self, stamp_ns: int, joint_names, velocities) -> None:
        if tuple(joint_names) != self.order.driven:  # the order is fixed at start; the driver sends ACTIVE_JOINTS
            raise ValueError(f"commands for {list(joint_names)}, the backend maps {list(self.order.driven)}")
        self.publisher.publish(Float64MultiArray(data=self.order.command(velocities)))
        self.sent += 1
