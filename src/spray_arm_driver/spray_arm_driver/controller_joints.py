"""The driver's joint velocities in a ros2_control controller's joint order (no rclpy here).

A `forward_command_controller` (e.g. `velocity_controllers/JointGroupVelocityController`) takes a
std_msgs/Float64MultiArray whose `data[i]` is the command of `joints[i]`, its own `joints` parameter, and nothing
else: no names travel with the command, so the order must be right before the first one is sent. The controller
may hold more joints than the driver drives (a tool axis on the same controller): those get 0.

    order = ControllerJointOrder(("elbow", "waist", "wrist_roll", "shoulder", "tool_tilt"), ACTIVE_JOINTS)
    order.command(qd)   # [qd[2], qd[0], qd[3], qd[1], 0.0] for qd in ACTIVE_JOINTS order
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class ControllerJointOrder:
    """Where each driven joint sits in the controller's `joints` list. ValueError (naming the joints) when the
    list misses one of `driven`, names a joint twice or holds an empty name: a configuration error at start."""

    def __init__(self, controller_joints: Sequence[str], driven: Sequence[str]):
        self.controller_joints = tuple(controller_joints)
        self.driven = tuple(driven)
        self.index = controller_joint_index(self.controller_joints, self.driven)

    def command(self, velocities) -> list[float]:
        """The Float64MultiArray data for `velocities` (rad/s, in `driven` order): one value per controller joint,
        0.0 for the joints the driver does not drive."""
        qd = np.asarray(velocities, dtype=float).reshape(-1)
        if qd.size != len(self.driven):
            raise ValueError(f"{qd.size} velocities for the {len(self.driven)} driven joints {list(self.driven)}")
        data = np.zeros(len(self.controller_joints))
        data[self.index] = qd
        return data.tolist()


def controller_joint_index(controller_joints: Sequence[str], driven: Sequence[str]) -> list[int]:
    """The index in `controller_joints` of each of `driven` (ValueError as ControllerJointOrder says)."""
    joints = list(controller_joints)
    if any(not isinstance(j, str) or not j.strip() for j in joints):
        raise ValueError(f"the controller's joints {joints} hold an empty name")
    twice = sorted({j for j in joints if joints.count(j) > 1})
    if twice:
        raise ValueError(f"the controller's joints {joints} name {twice} more than once")
    missing = [j for j in driven if j not in joints]
    if missing:
        raise ValueError(
            f"the controller's joints {joints} lack {missing}: the driver commands {list(driven)}, each must be "
            f"among the controller's joints (any order; extra joints get 0)"
        )
    return [joints.index(j) for j in driven]
