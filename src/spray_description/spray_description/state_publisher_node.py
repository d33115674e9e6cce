"""Robot state publisher (console script `state_publisher`), like stock robot_state_publisher: the robot's URDF
(`robot_description.py`: the arm's URDF on base_link with robot.yaml's mounts) on /robot_description
(std_msgs/String, transient local), its fixed joints once on /tf_static (transient local) and, for every
/joint_states message, the transforms of its movable joints on /tf, stamped with the joint state's stamp.

odom -> base_link is not published here: it comes from odometry (in simulation from the simulator).
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import transform_stamped
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from tf2_msgs.msg import TFMessage

from .config import StatePublisherConfig
from .kinematic_tree import KinematicTree
from .robot_description import joint_positions

NODE_NAME = "state_publisher"


class StatePublisherNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, StatePublisherConfig)
        self.p = Params(to_values(self.config))
        self.diag = DiagnosticsReporter(self, "description")
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        try:
            self.urdf = self.config.robot_urdf()
            self.tree = KinematicTree.from_urdf(self.urdf)
        except InvalidInputError as exc:
            self.diag.error(f"no robot description: {exc}")
            raise
        self.known = set(self.tree.movable_joints)
        self.pub_description = self.create_publisher(String, topics.ROBOT_DESCRIPTION, qos.LATCHED_QOS)
        self.pub_static = self.create_publisher(TFMessage, topics.TF_STATIC, qos.TF_STATIC_QOS)
        self.pub_tf = self.create_publisher(TFMessage, topics.TF, qos.TF_QOS)
        self.pub_description.publish(String(data=self.urdf))
        stamp = self.get_clock().now().to_msg()
        fixed = self.tree.fixed_transforms()
        self.pub_static.publish(TFMessage(transforms=[transform_stamped(T, p, c, stamp) for p, c, T in fixed]))
        # each arm's joint states (in its namespace; one arm: /joint_states), its joints named with its prefix
        self.arms = RobotGeometry.load(self.config.robot_geometry or None).arms
        for mount in self.arms:
            topic = topics.arm_topic(mount.namespace, topics.JOINT_STATES)
            self.create_subscription(
                JointState,
                topic,
                lambda msg, prefix=mount.frame_prefix: self.on_joint_state(msg, prefix),
                qos.SENSOR_QOS,
            )
        self.states = 0
        self.diag.ok("running", links=len(self.tree.links), fixed_joints=len(fixed), movable_joints=len(self.known))
        self.get_logger().info(
            f"state publisher: {self.tree.robot_name} ({len(self.tree.links)} links, root {self.tree.root}): "
            f"{topics.ROBOT_DESCRIPTION}, {topics.TF_STATIC} ({len(fixed)} fixed joints), "
            f"{topics.JOINT_STATES} -> {topics.TF}"
        )

    def on_joint_state(self, msg: JointState, prefix: str = "") -> None:
        try:
            # the arm's own joint names (its URDF's), then prefixed as the composed description has them
            known = {j[len(prefix) :] for j in self.known if j.startswith(prefix)} if prefix else self.known
            positions = {prefix + k: v for k, v in joint_positions(msg.name, msg.position, known).items()}
        except InvalidInputError as exc:
            self.diag.error(f"joint state rejected: {exc}")
            return
        if not positions:
            self.diag.warn(f"joint state names none of the robot's joints: {list(msg.name)}")
            return
        moving = self.tree.moving_transforms(positions)
        self.pub_tf.publish(TFMessage(transforms=[transform_stamped(T, p, c, msg.header.stamp) for p, c, T in moving]))
        self.states += 1
        self.diag.ok("running", joint_states=self.states, joints=len(positions))


def main(args=None) -> int:
    return spin_node(StatePublisherNode, args, config=StatePublisherConfig)


if __name__ == "__main__":
    sys.exit(main())
