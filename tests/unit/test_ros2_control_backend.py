"""The ros2_control backend's pieces without a graph: the command in the controller's joint order, the
configuration check at start, joint_state_broadcaster's /joint_states read by name, and the shipped controller YAML
against our joint names and the driver's defaults.

Run: scripts/run.sh python -m pytest tests/unit/test_ros2_control_backend.py -q
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from spray_arm_driver.config import DriverNodeConfig
from spray_arm_driver.controller_joints import ControllerJointOrder
from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import ConfigError, describe, from_values, params_file_values

CONFIG = Path(__file__).resolve().parents[2] / "src" / "spray_arm_driver" / "config"
QD = np.array([0.1, -0.2, 0.3, -0.4])  # in ACTIVE_JOINTS order


def _reference(controller_joints, qd):
    """The command by name lookup: what the controller's joint i must get."""
    by_name = dict(zip(ACTIVE_JOINTS, qd, strict=True))
    return [float(by_name.get(j, 0.0)) for j in controller_joints]


@pytest.mark.parametrize(
    "controller_joints",
    [
        ACTIVE_JOINTS,
        ("wrist_roll", "elbow", "shoulder", "waist"),
        ("elbow", "tool_tilt", "waist", "wrist_roll", "shoulder"),  # a joint of the controller we do not drive
        ("rail", "shoulder", "waist", "lift", "wrist_roll", "elbow"),
    ],
)
def test_the_command_is_in_the_controllers_order_with_zero_for_its_other_joints(controller_joints):
    order = ControllerJointOrder(controller_joints, ACTIVE_JOINTS)
    assert order.command(QD) == _reference(controller_joints, QD)
    rng = np.random.default_rng(7)
    for _ in range(20):
        qd = rng.uniform(-2, 2, 4)
        assert order.command(qd) == _reference(controller_joints, qd)


def test_every_permutation_maps_back_to_the_driven_joints():
    rng = np.random.default_rng(3)
    for _ in range(30):
        joints = [*ACTIVE_JOINTS, "extra_a", "extra_b"]
        rng.shuffle(joints)
        data = ControllerJointOrder(joints, ACTIVE_JOINTS).command(QD)
        back = [data[joints.index(j)] for j in ACTIVE_JOINTS]
        assert back == QD.tolist()
        assert [data[joints.index(j)] for j in ("extra_a", "extra_b")] == [0.0, 0.0]


@pytest.mark.parametrize(
    "controller_joints, words",
    [
        (("waist", "shoulder", "elbow"), ["lack", "wrist_roll"]),
        (("waist", "shoulder"), ["lack", "'elbow', 'wrist_roll'"]),
        (("waist", "shoulder", "elbow", "wrist_roll", "elbow"), ["more than once", "elbow"]),
        (("waist", "shoulder", "elbow", "wrist_roll", ""), ["empty name"]),
        ((), ["lack"]),
    ],
)
def test_a_controller_list_without_one_of_our_joints_is_a_clear_error(controller_joints, words):
    with pytest.raises(ValueError) as err:
        ControllerJointOrder(controller_joints, ACTIVE_JOINTS)
    for word in words:
        assert word in str(err.value)


def test_a_command_of_the_wrong_size_is_refused():
    order = ControllerJointOrder(ACTIVE_JOINTS, ACTIVE_JOINTS)
    with pytest.raises(ValueError, match="3 velocities"):
        order.command([0.0, 0.0, 0.0])


def test_the_driver_configuration_refuses_a_bad_joints_list_before_anything_runs():
    cfg = from_values(
        DriverNodeConfig,
        {"backend": "ros2_control", "ros2_control.joints": ["tool_tilt", "wrist_roll", "elbow", "shoulder", "waist"]},
    )
    assert cfg.ros2_control.joints == ("tool_tilt", "wrist_roll", "elbow", "shoulder", "waist")
    with pytest.raises(ConfigError, match=r"ros2_control\.joints.*lack \['shoulder'\]"):
        from_values(DriverNodeConfig, {"ros2_control.joints": ["waist", "elbow", "wrist_roll"]}, where="test")
    with pytest.raises(ConfigError, match="command_topic is empty"):
        from_values(DriverNodeConfig, {"ros2_control.command_topic": " "})
    with pytest.raises(ConfigError, match="not one of"):
        from_values(DriverNodeConfig, {"backend": "ros2"})


def test_joint_state_broadcaster_messages_are_read_by_name():
    """joint_state_broadcaster: the hardware's joints in its order, extra joints, effort NaN for a joint without an
    effort interface, velocity NaN for one without a velocity interface."""
    from sensor_msgs.msg import JointState

    from spray_core.errors import InvalidInputError
    from spray_core.ros.conversions import JointStateReader

    reader = JointStateReader(ACTIVE_JOINTS)
    names = ["elbow", "tool_tilt", "waist", "wrist_roll", "shoulder"]
    q = {"waist": -0.6, "shoulder": -1.0, "elbow": 1.45, "wrist_roll": 0.2, "tool_tilt": 0.7}
    qd = {"waist": 0.1, "shoulder": -0.2, "elbow": 0.3, "wrist_roll": -0.4, "tool_tilt": 9.0}
    msg = JointState(name=names, position=[q[n] for n in names], velocity=[qd[n] for n in names], effort=[math.nan] * 5)
    pos, vel = reader.read(msg)
    assert pos.tolist() == [q[j] for j in ACTIVE_JOINTS] and vel.tolist() == [qd[j] for j in ACTIVE_JOINTS]
    msg.velocity = [math.nan] * 5  # position-only hardware: velocity unknown, not an error
    pos, vel = reader.read(msg)
    assert pos.tolist() == [q[j] for j in ACTIVE_JOINTS] and vel is None
    msg.velocity = [0.0, 0.0, math.inf, 0.0, 0.0]
    with pytest.raises(InvalidInputError, match="non-finite"):
        reader.read(msg)
    msg.velocity, msg.position = [0.0] * 5, [0.0, 0.0, math.nan, 0.0, 0.0]
    with pytest.raises(InvalidInputError, match="non-finite"):
        reader.read(msg)


def test_the_shipped_controller_yaml_matches_our_joints_and_the_driver_defaults():
    doc = yaml.safe_load((CONFIG / "ros2_control_controllers.yaml").read_text())
    cm = doc["controller_manager"]["ros__parameters"]
    assert cm["update_rate"] >= 100  # /joint_states at the update rate: the driver wants >= 100 Hz
    assert cm["joint_state_broadcaster"]["type"] == "joint_state_broadcaster/JointStateBroadcaster"
    velocity = [name for name, v in cm.items() if isinstance(v, dict) and v.get("type", "").startswith("velocity_")]
    assert velocity == ["velocity_controller"]
    assert cm["velocity_controller"]["type"] == "velocity_controllers/JointGroupVelocityController"
    joints = doc["velocity_controller"]["ros__parameters"]["joints"]
    assert sorted(joints) == sorted(ACTIVE_JOINTS)

    # The driver's defaults, in its class and in its shipped file, point at this controller.
    defaults = {s.name: s.default for s in describe(DriverNodeConfig)}
    shipped = params_file_values(CONFIG / "driver.yaml", "velocity_driver")
    for values in (defaults, shipped):
        assert values["ros2_control.command_topic"] == "/velocity_controller/commands"  # the controller's ~/commands
        assert tuple(values["ros2_control.joints"]) == tuple(joints)
    assert doc["joint_state_broadcaster"]["ros__parameters"] == {}  # every joint: the driver reads its own by name
