"""The velocity driver (node process, `backend: ros2_control`) against a stand-in for ros2_control
(`ros2_control_standin.py`: a JointGroupVelocityController in its own joint order with a joint we do not drive, a
velocity hardware that integrates the commands, joint_state_broadcaster's /joint_states in the hardware's order):
the arm moves the way the twist asks, every command is in the controller's order with 0 for its extra joint, the
commands go to zero when the twists stop (the driver's STALE path; the controller itself would hold the last one),
and SIGTERM leaves a zero command standing. A joints list without one of ours stops the driver at start.

Run: scripts/run.sh python -m pytest tests/integration/test_driver_ros2_control.py -q
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from spray_arm_driver.kinematics import twist_to_joint_velocities  # noqa: E402
from spray_core.arm_model import ACTIVE_JOINTS, CAMERA_FRAME, QD_MAX, ArmModel  # noqa: E402
from spray_core.ros import qos, topics  # noqa: E402
from spray_core.ros.conversions import array_to_twist_stamped, ns_to_stamp  # noqa: E402
from spray_core.ros.process import child_env, stop_process  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PARAMS = ROOT / "src" / "spray_arm_driver" / "config" / "driver.yaml"
STANDIN = Path(__file__).resolve().parent / "ros2_control_standin.py"
TOPIC = "/velocity_controller/commands"
CONTROLLER_JOINTS = ("elbow", "tool_tilt", "waist", "wrist_roll", "shoulder")  # not ours: order, one extra joint
HARDWARE_JOINTS = ("tool_tilt", "shoulder", "wrist_roll", "waist", "elbow")  # joint_state_broadcaster's order
Q0 = {"waist": -0.6, "shoulder": -1.0, "elbow": 1.45, "wrist_roll": 0.2, "tool_tilt": 0.3}
TWIST = np.array([0.04, -0.03, 0.02, 0.0, 0.0, 0.2])  # (vx, vy, vz, wx, wy, wz) in hand_camera_optical


def _ours(names, values) -> np.ndarray:
    """ACTIVE_JOINTS' values out of a list in another order (by name, independently of the driver's reader)."""
    by_name = dict(zip(names, values, strict=True))
    return np.array([by_name[j] for j in ACTIVE_JOINTS])


class Harness:
    """The planner's twists at 30 Hz; records the controller's commands, /joint_states and the driver status."""

    def __init__(self, domain: int):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = n = rclpy.create_node("ros2_control_test_harness", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        self.commands: list[tuple[float, list[float]]] = []  # (receipt, data)
        self.states: list[tuple[float, JointState]] = []
        self.statuses: list[DiagnosticStatus] = []
        self.twist_enabled = False
        n.create_subscription(
            Float64MultiArray, TOPIC, lambda m: self.commands.append((time.monotonic(), list(m.data))), qos.AUDIT_QOS
        )
        n.create_subscription(
            JointState, topics.ROOT.JOINT_STATES, lambda m: self.states.append((time.monotonic(), m)), qos.AUDIT_QOS
        )
        n.create_subscription(DiagnosticStatus, topics.ROOT.DRIVER_STATUS, self.statuses.append, qos.COMMAND_QOS)
        self.pub_twist = n.create_publisher(TwistStamped, topics.ROOT.TWIST_CMD, qos.COMMAND_QOS)
        n.create_timer(1.0 / 30.0, self._publish_twist)

    def _publish_twist(self) -> None:
        if self.twist_enabled:
            stamp = ns_to_stamp(time.time_ns() - 5_000_000)  # an image 5 ms old (the driver is on the wall clock)
            self.pub_twist.publish(array_to_twist_stamped(TWIST, stamp=stamp, frame_id=CAMERA_FRAME))

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.005)
        return cond()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def joints(self, since: float = -np.inf) -> list[tuple[np.ndarray, np.ndarray]]:
        """(q, qd) of ACTIVE_JOINTS of the joint states received after `since`."""
        return [(_ours(m.name, m.position), _ours(m.name, m.velocity)) for t, m in self.states if t > since]

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _start(cmd, domain: int, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        cmd,
        env=child_env(domain, PYTHONUNBUFFERED=1),
        stdout=open(log, "w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _driver(domain: int, log: Path, joints=CONTROLLER_JOINTS) -> subprocess.Popen:
    # command_timeout and max_twist_age 0.2 s: 30 Hz twists from this harness may come that far apart on a loaded
    # machine (as test_driver_node); jacobian_lookahead 0: the check below takes the Jacobian at the measured joints
    return _start(
        [
            sys.executable,
            "-m",
            "spray_arm_driver.driver_node",
            "--ros-args",
            "--params-file",
            str(PARAMS),
            "-p",
            "backend:=ros2_control",
            "-p",
            f"ros2_control.joints:=[{','.join(joints)}]",
            "-p",
            "command_timeout:=0.2",
            "-p",
            "max_twist_age:=0.2",
            "-p",
            "jacobian_lookahead:=0.0",
        ],
        domain,
        log,
    )


@pytest.fixture
def graph(tmp_path, ros_domain):
    """(driver, stand-in, harness, driver log, stand-in log); all stopped at the end."""
    standin_log, driver_log = tmp_path / "standin.log", tmp_path / "driver.log"
    initial = ",".join(f"{k}={v}" for k, v in Q0.items())
    standin = _start(
        [
            sys.executable,
            str(STANDIN),
            "--joints",
            ",".join(CONTROLLER_JOINTS),
            "--hardware-joints",
            ",".join(HARDWARE_JOINTS),
            "--initial",
            initial,
        ],
        ros_domain,
        standin_log,
    )
    driver = _driver(ros_domain, driver_log)
    h = Harness(ros_domain)
    yield driver, standin, h, driver_log, standin_log
    h.close()
    for proc in (driver, standin):
        if proc.poll() is None:
            stop_process(proc)


def test_driver_drives_a_joint_group_velocity_controller(graph):
    driver, standin, h, log, standin_log = graph
    model = ArmModel()
    assert h.spin_until(
        lambda: h.node.count_publishers(TOPIC) > 0 and h.pub_twist.get_subscription_count() > 0 and len(h.states) > 20,
        20.0,
    ), log.read_text() + standin_log.read_text()
    h.spin_for(0.3)
    assert not h.commands  # nothing before the first twist
    q_start, qd_start = h.joints()[-1]
    np.testing.assert_allclose(q_start, [Q0[j] for j in ACTIVE_JOINTS])
    assert not np.any(qd_start)

    # 1. Twists: the commands are the controller's 5 values, the extra joint 0, and the arm moves as the twist asks.
    h.twist_enabled = True
    assert h.spin_until(lambda: len(h.commands) > 50, 5.0), log.read_text()
    t0 = time.monotonic()
    h.spin_for(0.5)
    for _, data in h.commands:
        assert len(data) == len(CONTROLLER_JOINTS) and data[CONTROLLER_JOINTS.index("tool_tilt")] == 0.0
    moving = h.joints(since=t0)
    assert len(moving) > 30
    errors, camera = [], []
    for q, qd in moving:
        expected = twist_to_joint_velocities(model.reduced_camera_jacobian(q), TWIST[[0, 1, 2, 5]], QD_MAX).qd
        errors.append(np.max(np.abs(qd - expected)))
        camera.append(model.reduced_camera_jacobian(q) @ qd)
    # the joint state's velocity is the command the driver computed from a joint state <= 1 update older (most of
    # the time: on a loaded machine a late twist now and then makes the driver brake for a moment)
    assert np.median(errors) < 2e-3 and np.percentile(errors, 80) < 5e-3, sorted(errors)
    np.testing.assert_allclose(np.median(camera, axis=0), TWIST[[0, 1, 2, 5]], atol=2e-3)
    q_moved = h.joints()[-1][0]
    expected_start = twist_to_joint_velocities(model.reduced_camera_jacobian(q_start), TWIST[[0, 1, 2, 5]], QD_MAX).qd
    assert np.all(np.sign(q_moved - q_start) == np.sign(expected_start))  # each joint moved the commanded way
    tool_tilt = [m.position[list(m.name).index("tool_tilt")] for _, m in h.states]
    assert set(tool_tilt) == {Q0["tool_tilt"]}

    # 2. The twists stop: the driver goes STALE and brings the commands to zero, which the controller then holds.
    h.twist_enabled = False
    assert h.spin_until(lambda: not any(h.commands[-1][1]), 2.0), h.commands[-1]
    assert h.spin_until(lambda: any(s.message == "STALE" for s in h.statuses[-3:]), 2.0)
    h.spin_for(0.3)
    stopped = h.joints(since=time.monotonic() - 0.25)
    assert stopped and all(not np.any(qd) for _, qd in stopped)
    assert np.array_equal(stopped[0][0], stopped[-1][0])  # the arm stands still

    # 3. Moving again, then SIGTERM: the driver's last word is a zero command, and it stands (no controller timeout).
    h.twist_enabled = True
    assert h.spin_until(lambda: np.any(h.joints()[-1][1]), 3.0)
    h.spin_for(0.2)
    assert np.any(h.commands[-1][1])
    driver.send_signal(signal.SIGTERM)
    h.twist_enabled = False
    assert h.spin_until(lambda: driver.poll() is not None, 5.0)
    assert driver.returncode == 0, log.read_text()
    h.spin_for(0.3)
    assert not any(h.commands[-1][1])
    after = h.joints(since=time.monotonic() - 0.2)
    assert after and all(not np.any(qd) for _, qd in after)
    assert "ros2_control backend" in log.read_text() and "zero velocity sent" in log.read_text()
    stop_process(standin)
    assert "0 dropped" in standin_log.read_text() and "0 updates with a wrong-size command" in standin_log.read_text()


def test_a_controller_joints_list_without_one_of_ours_stops_the_driver_at_start(ros_domain, tmp_path):
    log = tmp_path / "driver.log"
    proc = _driver(ros_domain, log, joints=("elbow", "waist", "wrist_roll"))
    try:
        code = proc.wait(timeout=20.0)
    finally:
        if proc.poll() is None:
            stop_process(proc)
    text = log.read_text()
    assert code == 2, text
    assert "ros2_control.joints" in text and "lack ['shoulder']" in text


def test_the_controller_holds_a_command_until_the_arm_guard_zeroes_it(ros_domain, tmp_path):
    """forward_command_controller has no timeout: a command stands after its sender is gone (here the harness's
    one message); `arm_guard --ros2-control-topic/--ros2-control-joints` (the launcher's stop when the driver dies)
    replaces it with zeros in the controller's size."""
    standin_log, guard_log = tmp_path / "standin.log", tmp_path / "guard.log"
    standin = _start(
        [sys.executable, str(STANDIN), "--joints", ",".join(CONTROLLER_JOINTS), "--initial", "waist=-0.6"],
        ros_domain,
        standin_log,
    )
    h = Harness(ros_domain)
    guard = None
    try:
        pub = h.node.create_publisher(Float64MultiArray, TOPIC, qos.LATEST_QOS)
        assert h.spin_until(lambda: pub.get_subscription_count() > 0 and len(h.states) > 5, 20.0)
        command = [0.0] * len(CONTROLLER_JOINTS)
        command[CONTROLLER_JOINTS.index("waist")] = 0.1
        pub.publish(Float64MultiArray(data=command))
        assert h.spin_until(lambda: h.joints()[-1][1][0] == 0.1, 3.0)
        h.spin_for(0.5)
        held = h.joints(since=time.monotonic() - 0.4)
        assert held and all(qd[0] == 0.1 for _, qd in held)  # still moving, 0.5 s after the only command
        assert held[-1][0][0] > held[0][0][0]
        guard = _start(
            [
                sys.executable,
                "-m",
                "spray_arm_driver.arm_guard",
                "--once",
                "--wait",  # it waits this long for every subscriber (here none on the sim's topics): discovery
                "5",
                "--duration",
                "0.2",
                "--ros2-control-topic",
                TOPIC,
                "--ros2-control-joints",
                ",".join(CONTROLLER_JOINTS),
            ],
            ros_domain,
            guard_log,
        )
        assert h.spin_until(lambda: guard.poll() is not None, 20.0), guard_log.read_text()
        assert guard.returncode == 0, guard_log.read_text()
        # the guard publishes on the controller's topic (how many subscribers it saw depends on discovery: the
        # harness may match after its last message on a loaded machine); what counts is that the arm stopped
        assert f"on {TOPIC}" in guard_log.read_text(), guard_log.read_text()
        h.spin_for(0.2)
        after = h.joints(since=time.monotonic() - 0.1)
        assert after and all(not np.any(qd) for _, qd in after)
    finally:
        h.close()
        for proc in (guard, standin):
            if proc is not None and proc.poll() is None:
                stop_process(proc)
    stop_process(standin)
    assert "0 updates with a wrong-size command" in standin_log.read_text()


def test_the_arm_guard_refuses_a_controller_without_one_of_our_joints(ros_domain, tmp_path):
    log = tmp_path / "guard.log"
    proc = _start(
        [
            sys.executable,
            "-m",
            "spray_arm_driver.arm_guard",
            "--once",
            "--ros2-control-topic",
            TOPIC,
            "--ros2-control-joints",
            "waist,elbow",
        ],
        ros_domain,
        log,
    )
    try:
        code = proc.wait(timeout=20.0)
    finally:
        if proc.poll() is None:
            stop_process(proc)
    assert code == 2 and "lack ['shoulder', 'wrist_roll']" in log.read_text(), log.read_text()
