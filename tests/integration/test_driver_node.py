"""The velocity driver node as a process: commands follow the twists with their stamps, the watchdog stops the arm,
bad twists are rejected on /diagnostics while the node keeps running, SIGTERM sends a zero command.

Run: scripts/run.sh python -m pytest tests/integration/test_driver_node.py -q
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from spray_arm_driver.kinematics import twist_to_joint_velocities  # noqa: E402
from spray_core.arm_model import ACTIVE_JOINTS, CAMERA_FRAME, QD_MAX, ArmModel  # noqa: E402
from spray_core.ros import qos, topics  # noqa: E402
from spray_core.ros.conversions import array_to_twist_stamped, ns_to_stamp, stamp_to_ns  # noqa: E402
from spray_core.ros.process import child_env, stop_process  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PARAMS = ROOT / "src" / "spray_arm_driver" / "config" / "driver.yaml"
DRIVER_STATUS = "/arm/driver_status"
Q = np.array([-0.6, -1.0, 1.45, 0.2])
TWIST = np.array([0.04, -0.03, 0.02, 0.0, 0.0, 0.2])  # (vx, vy, vz, wx, wy, wz) in hand_camera_optical
ATOL = 1e-9


def _driver(domain: int, log_path: Path, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "spray_arm_driver.driver_node",
        "--ros-args",
        "--params-file",
        str(PARAMS),
        "-p",
        "use_sim_time:=false",
        *extra,
    ]
    return subprocess.Popen(
        cmd,
        env=child_env(domain, PYTHONUNBUFFERED=1),
        stdout=open(log_path, "w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


class Harness:
    """Plays simulator (joint states at 100 Hz) and planner (twists at 30 Hz) on a private domain."""

    def __init__(self, domain: int, joint_states: bool = True):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("driver_test_harness", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.commands: list[tuple[float, int, list[str], np.ndarray]] = []  # (receipt, stamp ns, names, qd)
        self.statuses: list[DiagnosticStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.sent_stamps: list[int] = []
        self.twist_enabled = False
        self.twist_values = TWIST.copy()
        self.twist_frame = CAMERA_FRAME
        self._k = 0
        n = self.node
        n.create_subscription(JointState, topics.ROOT.JOINT_VELOCITY_CMD, self._on_cmd, qos.COMMAND_QOS)
        n.create_subscription(DiagnosticStatus, DRIVER_STATUS, self.statuses.append, qos.COMMAND_QOS)
        n.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, lambda m: self.diagnostics.extend(m.status), qos.EVENT_QOS
        )
        self.pub_js = n.create_publisher(JointState, topics.ROOT.JOINT_STATES, qos.SENSOR_QOS)
        self.pub_twist = n.create_publisher(TwistStamped, topics.ROOT.TWIST_CMD, qos.COMMAND_QOS)
        if joint_states:
            n.create_timer(0.01, self._publish_joint_state)
        n.create_timer(1.0 / 30.0, self._publish_twist)

    def _on_cmd(self, msg: JointState) -> None:
        self.commands.append(
            (time.monotonic(), stamp_to_ns(msg.header.stamp), list(msg.name), np.array(msg.velocity, float))
        )

    def _publish_joint_state(self) -> None:
        msg = JointState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = list(ACTIVE_JOINTS)
        msg.position = [float(v) for v in Q]
        msg.velocity = [0.0] * 4
        self.pub_js.publish(msg)

    def next_stamp(self, age: float = 0.005) -> int:
        """The stamp of the "image" a twist answers: `age` s before now (the driver runs on the wall clock)."""
        self._k += 1
        return max(time.time_ns() - int(age * 1e9), self.sent_stamps[-1] + 1 if self.sent_stamps else 0)

    def send_twist(self, values, frame=CAMERA_FRAME, age: float = 0.005) -> int:
        stamp = self.next_stamp(age)
        msg = array_to_twist_stamped(np.zeros(6), stamp=ns_to_stamp(stamp), frame_id=frame)
        t = msg.twist
        t.linear.x, t.linear.y, t.linear.z = (float(v) for v in values[:3])  # NaN allowed here on purpose
        t.angular.x, t.angular.y, t.angular.z = (float(v) for v in values[3:])
        self.pub_twist.publish(msg)
        self.sent_stamps.append(stamp)
        return stamp

    def _publish_twist(self) -> None:
        if self.twist_enabled:
            self.send_twist(self.twist_values, self.twist_frame)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.005)
        return cond()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _level(s: DiagnosticStatus) -> int:
    return s.level[0] if isinstance(s.level, bytes) else int(s.level)


def _values(s: DiagnosticStatus) -> dict:
    return {kv.key: kv.value for kv in s.values}


@pytest.fixture
def make_driver_and_harness(tmp_path, ros_domain):
    """The driver process with the given extra parameters, and the harness; both stopped at the end."""
    started = []

    def make(*extra):
        log = tmp_path / "driver.log"
        # The harness's joints stand still: the Jacobian belongs at the measured joints (no lookahead), so the
        # commands can be checked against the kinematics at Q exactly.
        proc = _driver(ros_domain, log, "-p", "jacobian_lookahead:=0.0", *extra)
        h = Harness(ros_domain)
        started.append((proc, h))
        return proc, h, log

    yield make
    for proc, h in started:
        h.close()
        if proc.poll() is None:
            stop_process(proc)


@pytest.fixture
def driver_and_harness(make_driver_and_harness):
    # command_timeout and max_twist_age 0.2 s: twists from this harness may come that far apart on a loaded machine
    return make_driver_and_harness("-p", "command_timeout:=0.2", "-p", "max_twist_age:=0.2")


def test_driver_follows_twists_propagates_stamps_stops_and_rejects_nan(driver_and_harness):
    """Realtime (wall clock). command_timeout 0.2 s here: the default 0.05 s leaves 17 ms of jitter margin over
    30 Hz twists, too little for a test harness on a loaded 2-core machine (the watchdog is unit-tested)."""
    proc, h, log = driver_and_harness
    expected = twist_to_joint_velocities(ArmModel().reduced_camera_jacobian(Q), TWIST[[0, 1, 2, 5]], QD_MAX).qd
    assert h.spin_until(
        lambda: (
            h.node.count_publishers(topics.ROOT.JOINT_VELOCITY_CMD) > 0
            and h.node.count_subscribers(topics.ROOT.TWIST_CMD) > 0
        ),
        15.0,
    ), log.read_text()
    h.spin_for(0.3)  # joint states flow
    assert not h.commands  # nothing before the first twist

    # 1. Commands follow the twist, at the control rate plus one answer per twist, stamped with the twists.
    h.twist_enabled = True
    assert h.spin_until(lambda: len(h.commands) > 5 and np.allclose(h.commands[-1][3], expected, atol=ATOL), 5.0), (
        h.commands[-3:],
        expected,
        log.read_text(),
    )
    n0, t0 = len(h.commands), time.monotonic()
    h.spin_for(1.0)
    window = h.commands[n0:]
    assert len(window) / (time.monotonic() - t0) > 70.0  # 100 Hz timer + 30 Hz answers (loose: shared CPU)
    for _, stamp, names, qd in window:
        assert names == list(ACTIVE_JOINTS)
        np.testing.assert_allclose(qd, expected, atol=ATOL)
        assert stamp in h.sent_stamps
    answered = {c[1] for c in h.commands}
    # every twist got a command with its stamp, but for a twist the driver judged late (older than max_twist_age
    # on arrival: a loaded machine's delivery; CI once missed one)
    missing = [s for s in h.sent_stamps[1:-1] if s not in answered]
    assert len(missing) <= max(1, len(h.sent_stamps) // 50), (len(missing), len(h.sent_stamps), log.read_text())
    ok = [s for s in h.statuses if s.message == "OK"]
    assert ok and _level(ok[-1]) == DiagnosticStatus.OK[0]
    assert float(_values(ok[-1])["min_singular_value"]) > 0.02 and _values(ok[-1])["limit_scale"] == "1"

    # 2. The planner stops: the watchdog brings the velocities to zero, still stamped with the last twist.
    h.twist_enabled = False
    h.spin_for(0.05)
    last = h.sent_stamps[-1]
    assert h.spin_until(lambda: h.commands[-1][1] == last and not np.any(h.commands[-1][3]), 2.0)
    assert h.spin_until(lambda: any(s.message == "STALE" for s in h.statuses[-3:]), 2.0)
    stale = [s for s in h.statuses if s.message == "STALE"][-1]
    assert "twist stale" in _values(stale)["reason"] and float(_values(stale)["stale_age"]) > 0.2
    h.spin_for(0.3)
    assert {c[1] for c in h.commands[-20:]} == {last} and not any(np.any(c[3]) for c in h.commands[-20:])

    # 3. A NaN twist: rejected with a /diagnostics error; the command (with its stamp) decays; the node goes on.
    h.twist_enabled = True
    assert h.spin_until(lambda: np.allclose(h.commands[-1][3], expected, atol=ATOL), 3.0)
    h.twist_enabled = False
    n_diag = len(h.diagnostics)
    nan_stamp = h.send_twist([math.nan, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert h.spin_until(
        lambda: any(
            _level(s) == DiagnosticStatus.ERROR[0] and "twist rejected" in s.message and "non-finite" in s.message
            for s in h.diagnostics[n_diag:]
        ),
        3.0,
    )
    assert h.spin_until(lambda: h.commands[-1][1] == nan_stamp and not np.any(h.commands[-1][3]), 2.0)
    assert any(c[1] == nan_stamp for c in h.commands)
    wrong = h.send_twist(TWIST, frame="base_link")
    assert h.spin_until(lambda: any("frame 'base_link'" in s.message for s in h.diagnostics[n_diag:]), 3.0)
    assert h.spin_until(lambda: any(c[1] == wrong for c in h.commands), 2.0)
    assert proc.poll() is None
    h.twist_enabled = True  # good twists are followed again
    assert h.spin_until(lambda: h.commands[-1][1] > wrong and np.allclose(h.commands[-1][3], expected, atol=ATOL), 3.0)
    rejected = [s for s in h.statuses if int(_values(s).get("rejected_twists", "0")) >= 2]
    assert rejected

    # 4. SIGTERM while moving: the last command is zero, the process exits cleanly.
    h.spin_for(0.2)
    assert np.any(h.commands[-1][3])
    proc.send_signal(signal.SIGTERM)
    h.twist_enabled = False
    assert h.spin_until(lambda: proc.poll() is not None, 5.0)
    h.spin_for(0.2)
    assert proc.returncode == 0, log.read_text()
    assert not np.any(h.commands[-1][3])
    assert "zero velocity sent" in log.read_text()


def test_unknown_backend_fails_at_startup(ros_domain, tmp_path):
    log = tmp_path / "driver.log"
    proc = _driver(ros_domain, log, "-p", "backend:=no_such_backend")
    try:
        code = proc.wait(timeout=20.0)
    finally:
        if proc.poll() is None:
            stop_process(proc)
    text = log.read_text()
    assert code == 2, text
    assert "backend" in text and "'no_such_backend'" in text and "sim" in text


def test_lockstep_with_the_simulator_under_sim_time(ros_domain, tmp_path):
    """Simulator in lockstep (/clock) + driver with use_sim_time + a stand-in planner that answers every hand frame
    (one answer 0.3 s of wall time late, within the lockstep timeout: a lockstep pause), then stops answering.
    Every answered frame gets a command with its stamp before the simulator moves on (no late commands, no
    lockstep timeouts while answered), the pause does not trip the watchdog, and after the planner stops the
    driver goes STALE and brings the commands to zero."""
    from sensor_msgs.msg import Image

    import spray_sim.sim_node  # noqa: F401 - installed with the workspace (a missing one fails)

    domain, pause_at, stop_at = ros_domain, 20, 45
    h = Harness(domain, joint_states=False)  # the simulator publishes /joint_states; twists answer frames here
    frames: list[int] = []
    pending: list[tuple[float, int]] = []  # (wall time due, stamp) of answers to send

    def on_image(msg):
        stamp = stamp_to_ns(msg.header.stamp)
        frames.append(stamp)
        if len(frames) < stop_at:
            pending.append((time.monotonic() + (0.3 if len(frames) == pause_at else 0.0), stamp))

    h.node.create_subscription(Image, topics.ROOT.HAND_IMAGE, on_image, qos.SENSOR_QOS)
    env = child_env(domain, PYTHONUNBUFFERED=1)
    driver_log, sim_log = tmp_path / "driver.log", tmp_path / "sim.log"
    driver = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "spray_arm_driver.driver_node",
            "--ros-args",
            "--params-file",
            str(PARAMS),
            "-p",
            "use_sim_time:=true",
        ],
        env=env,
        stdout=open(driver_log, "w"),
        stderr=subprocess.STDOUT,
    )
    # The simulator waits for the driver's command publisher, not for the planner -> driver link: make sure the
    # first twist is not sent before the driver subscribes.
    assert h.spin_until(lambda: h.pub_twist.get_subscription_count() > 0, 15.0), driver_log.read_text()
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "spray_sim.sim_node",
            "--ros-args",
            "--params-file",
            str(ROOT / "src" / "spray_sim" / "config" / "sim.yaml"),
            "-p",
            "max_sim_time:=1.8",
            "-p",
            "num_leaves:=2",
            "-p",
            "publish_scene_camera:=false",
            "-p",
            "lockstep_timeout:=0.6",
        ],
        env=env,
        stdout=open(sim_log, "w"),
        stderr=subprocess.STDOUT,
    )
    try:
        end = time.monotonic() + 35.0
        while sim.poll() is None and time.monotonic() < end:
            h.ex.spin_once(timeout_sec=0.002)
            now = time.monotonic()
            for due, stamp in [p for p in pending if p[0] <= now]:
                pending.remove((due, stamp))
                k = frames.index(stamp)
                msg = array_to_twist_stamped(
                    [0.04 * math.sin(k / 8.0), 0.0, 0.02, 0.0, 0.0, 0.2],
                    stamp=ns_to_stamp(stamp),
                    frame_id=CAMERA_FRAME,
                )
                h.pub_twist.publish(msg)
                h.sent_stamps.append(stamp)
        h.spin_for(0.5)
        assert sim.poll() is not None, "simulator did not finish"
    finally:
        stop_process(sim)
        stop_process(driver)
        h.close()
    sim_text = sim_log.read_text()
    assert sim.returncode == 0, sim_text
    final = [s for s in h.diagnostics if s.name.startswith("simulator") and s.message.startswith("finished")]
    assert final, sim_text
    stats = _values(final[-1])
    answered_frames = frames[: stop_at - 1]
    commanded = {c[1] for c in h.commands}
    assert [f for f in answered_frames if f not in commanded] == []
    assert int(stats["rejected_commands"]) == 0
    assert int(stats["lockstep_timeouts"]) == len(frames) - len(answered_frames)  # only the unanswered frames
    # Late commands (acting after their effective time) are only the watchdog's decelerations once the planner
    # stopped: they carry the last answer's stamp, whose effective time has passed.
    last_answered = answered_frames[-1]
    decelerations = sum(c[1] == last_answered for c in h.commands) - 1
    assert decelerations > 0 and int(stats["late_commands"]) <= decelerations
    # While the planner answered (the 0.3 s pause included) the watchdog never tripped.
    during = [s for s in h.statuses if 0 <= int(_values(s)["stamp_ns"]) < last_answered]
    assert during and all(s.message == "OK" for s in during), {s.message for s in during}
    # After it stopped: STALE, and the commands (stamped with the last answer) reach zero.
    after = [s for s in h.statuses if int(_values(s)["stamp_ns"]) == last_answered]
    assert any(s.message == "STALE" and "twist stale" in _values(s)["reason"] for s in after)
    assert h.commands[-1][1] == last_answered and not np.any(h.commands[-1][3]), driver_log.read_text()


def test_after_a_stall_the_queued_twists_of_old_frames_are_not_executed(make_driver_and_harness):
    """A planner stalled 1.5 s (SIGSTOP/SIGCONT) used to hand the driver ten queued twists answering frames up
    to 327 ms old, all executed. Now (1) a burst of ten twists answering frames 297 ms to 0 ms old: the driver
    keeps only the newest (its subscription holds one), none older than the bound ever moves the arm, the newest
    does (unless this machine delivered it late too); (2) twists that do arrive but answer frames older than the
    bound (two frame periods, less a control period of room) are counted as late, never executed, and the
    driver says LATE, not lost."""
    proc, h, log = make_driver_and_harness()  # the shipped bounds
    assert h.spin_until(
        lambda: (
            h.node.count_publishers(topics.ROOT.JOINT_VELOCITY_CMD) > 0
            and h.node.count_subscribers(topics.ROOT.TWIST_CMD) > 0
        ),
        15.0,
    ), log.read_text()
    h.spin_for(0.3)
    burst_twist = TWIST * 2.0
    expected = twist_to_joint_velocities(ArmModel().reduced_camera_jacobian(Q), burst_twist[[0, 1, 2, 5]], QD_MAX).qd
    stamps = [h.send_twist(burst_twist, age=0.297 - 0.033 * k) for k in range(10)]
    h.spin_for(1.0)
    for _, stamp, _, qd in h.commands:
        if stamp in stamps[:-2]:  # answering frames at least 66 ms old when sent: never a motion
            assert not np.any(qd), (stamp, qd)
    late_now = max((int(_values(s).get("late_twists", "0")) for s in h.statuses), default=0)
    if late_now == 0:  # the newest came in time: it was executed
        moving = [qd for _, stamp, _, qd in h.commands if stamp == stamps[-1] and np.any(qd)]
        assert moving and np.all(np.sign(moving[0]) == np.sign(expected)), log.read_text()
    h.spin_for(0.3)  # stopped again
    old = []
    for _ in range(3):
        old.append(h.send_twist(burst_twist, age=0.3))
        h.spin_for(0.1)
    h.spin_for(0.3)
    assert not any(np.any(qd) for _, stamp, _, qd in h.commands if stamp in old)
    late = max(int(_values(s).get("late_twists", "0")) for s in h.statuses)
    assert late >= late_now + 3, [_values(s).get("late_twists") for s in h.statuses[-5:]]
    assert any(s.message == "LATE" for s in h.statuses), [s.message for s in h.statuses[-10:]]
    assert any(_level(d) == DiagnosticStatus.WARN[0] and "twist late" in d.message for d in h.diagnostics)
