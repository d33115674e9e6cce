"""The crop scheduler node as a process, on the two-arm robot file (spray_core/robot_two_arms.yaml): every input
CropArray answered on each arm's <ns>/perception/crops with that frame's header and only that arm's crops, each
crop on exactly one arm, the decisions and their reasons on /scheduler/decisions (the same the rule makes
in-process from the same inputs), a miss reported on an arm's task state moving the crop to the other arm, which
then gets it even after the scene camera lost it (predicted to the frame's stamp); bad input (non-finite crops,
missing, stale or non-finite platform velocity) reported on /diagnostics and never scheduled on; a one-arm robot
refused at start (exit 2).

Each test runs with a ROS_DOMAIN_ID of its own (the conftest's `ros_domains`) and localhost discovery; the node
is stopped with SIGTERM, then SIGKILL.

Run: scripts/run.sh python -m pytest tests/integration/test_scheduler_node.py -q
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from spray_core.robot import RobotGeometry  # noqa: E402
from spray_core.ros import qos, topics  # noqa: E402
from spray_core.ros.conversions import ns_to_stamp, stamp_to_ns  # noqa: E402
from spray_core.ros.process import child_env, stop_process  # noqa: E402
from spray_interfaces.msg import Crop, CropArray, SprayTaskState  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PARAMS = ROOT / "src" / "spray_planner" / "config" / "crop_scheduler.yaml"
TWO_ARMS = ROOT / "src" / "spray_core" / "spray_core" / "robot_two_arms.yaml"
ARMS = ("arm_front", "arm_rear")
V = 0.5  # m/s, the platform
T0_NS = 100 * 10**9  # the first frame's stamp
ROW_Y, CROP_Z, D = -0.30, 0.02, 0.045
# At T0: crop 1 is the front arm's (both idle: a tie, to the front); crop 2, 0.15 m behind it, the rear arm's (the
# front one, spraying crop 1, would be late for it); crop 3, far ahead, the front arm's again (more time to spare
# there than behind crop 2 on the rear arm).
CROPS_AT_T0 = {1: 0.90, 2: 1.05, 3: 2.50}
VIEW = 0.3  # m: the scene camera loses a crop below this x (under the robot)
TIMEOUT = 15.0


def _start(domain: int, log_path: Path, *params: str) -> tuple[subprocess.Popen, object]:
    cmd = [sys.executable, "-m", "spray_planner.scheduler_node", "--ros-args", "--params-file", str(PARAMS)]
    for p in params:
        cmd += ["-p", p]
    log = open(log_path, "w")
    proc = subprocess.Popen(
        cmd, env=child_env(domain, PYTHONUNBUFFERED=1), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    return proc, log


class Harness:
    """The test's side of the graph: the scene localizer's and the planners' topics in, the scheduler's out."""

    def __init__(self, domain: int, inputs: bool = True):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("scheduler_probe", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        n = self.node
        if inputs:
            self.open_inputs()
        self.pub_state = {
            arm: n.create_publisher(SprayTaskState, topics.arm_topic(f"/{arm}", topics.TASK_STATE), qos.EVENT_QOS)
            for arm in ARMS
        }
        self.out: dict[str, list[CropArray]] = {arm: [] for arm in ARMS}
        self.out_topics = {arm: topics.arm_topic(f"/{arm}", topics.ARM_CROPS) for arm in ARMS}
        for arm in ARMS:
            n.create_subscription(CropArray, self.out_topics[arm], self.out[arm].append, qos.AUDIT_QOS)
        self.decisions: list[DiagnosticStatus] = []
        n.create_subscription(
            DiagnosticArray, topics.SCHEDULER_DECISIONS, lambda m: self.decisions.extend(m.status), qos.AUDIT_QOS
        )
        self.diagnostics: list[DiagnosticStatus] = []
        n.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, lambda m: self.diagnostics.extend(m.status), qos.AUDIT_QOS
        )

    def open_inputs(self) -> None:
        """The scene localizer's publishers (the crops, the platform velocity)."""
        self.pub_crops = self.node.create_publisher(CropArray, topics.CROPS, qos.COMMAND_QOS)
        self.pub_vel = self.node.create_publisher(TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, qos.COMMAND_QOS)

    def spin_until(self, cond, timeout: float = TIMEOUT) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.02)
        return cond()

    def linked(self) -> bool:
        """Our publishers matched by the node and the node's outputs matched by us, then a moment more."""
        pubs = [self.pub_crops, self.pub_vel, *self.pub_state.values()]
        answers = [*self.out_topics.values(), topics.SCHEDULER_DECISIONS]
        ok = self.spin_until(
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs)
                and all(self.node.count_publishers(t) > 0 for t in answers)
            )
        )
        self.spin_until(lambda: False, 0.3)
        return ok

    def velocity(self, t_ns: int, vx: float = V) -> None:
        msg = TwistWithCovarianceStamped()
        msg.header.stamp, msg.header.frame_id = ns_to_stamp(t_ns), topics.BASE_LINK
        msg.twist.twist.linear.x = vx
        self.pub_vel.publish(msg)

    def frame(self, t_ns: int, crops: dict[int, float]) -> None:
        """A scene frame at t_ns: the crops {id: x}, and wait until both arms got their answer to it."""
        msg = CropArray()
        msg.header.stamp, msg.header.frame_id = ns_to_stamp(t_ns), topics.BASE_LINK
        for cid, x in crops.items():
            c = Crop()
            c.id = cid
            c.position.x, c.position.y, c.position.z = x, ROW_Y, CROP_Z
            c.diameter, c.position_stddev, c.observations = D, 0.005, 10
            c.last_seen = msg.header.stamp
            msg.crops.append(c)
        self.pub_crops.publish(msg)
        assert self.spin_until(lambda: all(self.answer(arm, t_ns) is not None for arm in ARMS)), (
            f"no answer to the frame at {t_ns * 1e-9:.3f} s on both arms"
        )

    def answer(self, arm: str, t_ns: int) -> CropArray | None:
        return next((m for m in self.out[arm] if stamp_to_ns(m.header.stamp) == t_ns), None)

    def state(self, arm: str, t_ns: int, state: str, crop_id: int, reason: str = "") -> None:
        msg = SprayTaskState(state=state, reason=reason, crop_id=crop_id, nozzle_open=state == "SPRAY")
        msg.header.stamp, msg.header.frame_id = ns_to_stamp(t_ns), topics.BASE_LINK
        self.pub_state[arm].publish(msg)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _values(status: DiagnosticStatus) -> dict:
    return {kv.key: kv.value for kv in status.values}


def _decision(h: Harness, crop_id: int, kind: str):
    for s in h.decisions:
        if s.name == "crop_scheduler" and _values(s)["crop_id"] == str(crop_id) and s.message.startswith(kind + ":"):
            return s
    return None


def _diag(h: Harness, level, *words):
    for s in h.diagnostics:
        if s.name.startswith("crop_scheduler") and s.level == level and all(w in s.message for w in words):
            return s
    return None


def _positions(t_ns: int) -> dict[int, float]:
    dt = (t_ns - T0_NS) * 1e-9
    return {cid: x - V * dt for cid, x in CROPS_AT_T0.items()}


@pytest.fixture
def node_and_harness(ros_domains, tmp_path):
    (domain,) = ros_domains(1)
    proc, log = _start(domain, tmp_path / "crop_scheduler.log", f"robot_geometry:={TWO_ARMS}")
    h = Harness(domain)

    def output() -> str:
        log.flush()
        return (tmp_path / "crop_scheduler.log").read_text()

    try:
        assert h.linked(), f"the scheduler did not come up:\n{output()}"
        yield proc, h, output
    finally:
        h.close()
        code = stop_process(proc)
        log.close()
        assert code == 0, f"exit {code} on SIGTERM:\n{(tmp_path / 'crop_scheduler.log').read_text()}"


def _reference():
    """The rule in-process, built as the node builds it, fed the frame at T0."""
    from spray_core.arm_model import ArmModel
    from spray_planner.config import CropSchedulerConfig
    from spray_planner.crop_scheduler import CropScheduler, SchedulerArm, SeenCrop, stretch_from_window

    cfg, model = CropSchedulerConfig(), ArmModel()
    arms = [
        SchedulerArm(
            a.name,
            stretch_from_window(a.base_from_arm, cfg.joint_margin, 2.8, cfg.default_diameter, model),
            cfg.schedule.arm_accel,
            cfg.schedule.arm_speed,
        )
        for a in RobotGeometry.load(TWO_ARMS).arms
    ]
    s = CropScheduler(arms, cfg.schedule)
    return s, s.update(T0_NS * 1e-9, [SeenCrop(i, x, ROW_Y, CROP_Z, D) for i, x in CROPS_AT_T0.items()], V)


def test_two_arms_share_the_crops_and_a_miss_moves_a_crop(node_and_harness):
    proc, h, output = node_and_harness
    # before any platform velocity: answered, empty, nothing decided
    h.frame(T0_NS - 100_000_000, _positions(T0_NS - 100_000_000))
    assert all(not h.answer(arm, T0_NS - 100_000_000).crops for arm in ARMS) and h.decisions == []

    h.velocity(T0_NS)
    h.spin_until(lambda: False, 0.2)
    h.frame(T0_NS, _positions(T0_NS))
    assert h.spin_until(lambda: len(h.decisions) >= 3), f"decisions: {[s.message for s in h.decisions]}\n{output()}"
    got = {int(_values(s)["crop_id"]): _values(s)["arm"] for s in h.decisions}
    assert got == {1: "arm_front", 2: "arm_rear", 3: "arm_front"}, [s.message for s in h.decisions]
    _, expected = _reference()
    assert [(d.crop_id, d.arm, d.reason) for d in expected] == [
        (int(_values(s)["crop_id"]), _values(s)["arm"], s.message) for s in h.decisions
    ]
    for s in h.decisions:
        assert s.level == DiagnosticStatus.OK and s.message.startswith("assigned: the most time to spare (arm_front ")
        assert float(_values(s)["spare_s"]) >= 0 and "arm_rear " in s.message
    assert "arm_front -" in _decision(h, 2, "assigned").message  # the front arm would be late for crop 2
    # each arm's answer: the input's header, only its crops, each crop on exactly one arm
    front, rear = (h.answer(arm, T0_NS) for arm in ARMS)
    assert front.header.frame_id == rear.header.frame_id == topics.BASE_LINK
    assert [c.id for c in front.crops] == [1, 3] and [c.id for c in rear.crops] == [2]
    assert front.crops[0].position.x == pytest.approx(CROPS_AT_T0[1]) and front.crops[0].diameter == D

    # the arms at work: the front on crop 1 (sprayed), then crop 3; the rear on crop 2
    def at(rel_s: float) -> int:
        return T0_NS + round(rel_s * 1e9)

    h.state("arm_front", at(0.1), "PREPOSITION", 1, "next crop 1")
    h.state("arm_rear", at(0.1), "PREPOSITION", 2, "next crop 2")
    h.state("arm_front", at(1.5), "SPRAY", 1, "converged")
    h.state("arm_front", at(2.0), "RELEASE", 1, "sprayed 0.50 s")
    h.state("arm_front", at(2.05), "PREPOSITION", 3, "next crop 3")
    h.spin_until(lambda: False, 0.5)
    for rel in (0.5, 1.0, 1.5, 2.0):  # the camera loses crops under the robot
        t = at(rel)
        h.velocity(t)
        h.frame(t, {cid: x for cid, x in _positions(t).items() if x >= VIEW})
    t = at(2.0)
    assert [c.id for c in h.answer("arm_front", t).crops] == [3]  # crop 1 sprayed: no longer listed
    assert [c.id for c in h.answer("arm_rear", t).crops] == [2]
    assert h.answer("arm_rear", t).crops[0].position.x == pytest.approx(_positions(t)[2], abs=1e-6)  # predicted
    assert len(h.decisions) == 3

    # a miss: the front arm aborts crop 3; the rear arm, busy with crop 2 until 4.19 s, has time for it after
    n = len(h.decisions)
    h.state("arm_front", at(2.5), "ABORT", 3, "no convergence within 2.5 s")
    assert h.spin_until(lambda: len(h.decisions) > n), f"no decision after the miss:\n{output()}"
    moved = h.decisions[n]
    assert _values(moved)["crop_id"] == "3" and _values(moved)["arm"] == "arm_rear", moved.message
    assert moved.message.startswith("re-assigned: arm_front missed it (aborted: no convergence within 2.5 s)")
    assert float(_values(moved)["spare_s"]) > 0 and moved.level == DiagnosticStatus.OK
    # crop 3 is out of the camera's view by 4.5 s: the rear arm gets it all the same, predicted to the frame's stamp
    for rel in (3.0, 4.5):
        t = at(rel)
        h.velocity(t)
        h.frame(t, {cid: x for cid, x in _positions(t).items() if x >= VIEW})
    t = at(4.5)
    assert _positions(t)[3] < VIEW  # not in this frame's input
    rear = h.answer("arm_rear", t)
    assert [c.id for c in rear.crops] == [2, 3] and [c.id for c in h.answer("arm_front", t).crops] == []
    assert rear.crops[1].position.x == pytest.approx(_positions(t)[3], abs=1e-6)
    # never one crop on two arms, in any answer
    for arm_a, arm_b in [ARMS]:
        for a in h.out[arm_a]:
            b = h.answer(arm_b, stamp_to_ns(a.header.stamp))
            assert b is None or not {c.id for c in a.crops} & {c.id for c in b.crops}
    assert proc.poll() is None
    assert "crop 3 -> arm_rear" in output()  # each decision logged too
    assert _diag(h, DiagnosticStatus.OK, "scheduling") is not None


def test_bad_input_is_reported_and_never_scheduled_on(node_and_harness):
    proc, h, output = node_and_harness
    t = T0_NS
    h.frame(t, {1: 1.0})  # no platform velocity yet
    assert h.spin_until(lambda: _diag(h, DiagnosticStatus.WARN, "no (finite) platform velocity") is not None)
    h.velocity(t, math.nan)
    assert h.spin_until(lambda: _diag(h, DiagnosticStatus.ERROR, "non-finite platform velocity") is not None)
    h.frame(t + 10**8, {1: 0.95})
    h.velocity(t)  # a good velocity, then crops 2 s later: stale
    h.spin_until(lambda: False, 0.2)
    h.frame(t + 2 * 10**9, {1: 0.0})
    assert h.spin_until(lambda: _diag(h, DiagnosticStatus.WARN, "platform velocity stale") is not None)
    assert h.decisions == [] and all(not m.crops for arm in ARMS for m in h.out[arm])
    # a crop with a NaN position: dropped from the frame, the others scheduled
    t = T0_NS + 3 * 10**9
    h.velocity(t)
    h.spin_until(lambda: False, 0.2)
    msg_crops = {5: math.nan, 6: 1.2}
    h.frame(t, msg_crops)
    assert h.spin_until(lambda: _diag(h, DiagnosticStatus.ERROR, "non-finite position") is not None)
    assert h.spin_until(lambda: len(h.decisions) >= 1)
    assert {_values(s)["crop_id"] for s in h.decisions} == {"6"}
    assert all(5 not in {c.id for c in h.answer(arm, t).crops} for arm in ARMS)
    # an unknown task state: ignored, reported
    h.state("arm_front", t, "DANCING", 6)
    assert h.spin_until(lambda: _diag(h, DiagnosticStatus.ERROR, "unknown state") is not None)
    assert proc.poll() is None, output()


def test_the_shares_open_only_once_the_crops_have_a_publisher(ros_domains, tmp_path):
    """The simulator's lockstep waits for each arm's share publisher before its first frame: they appear only once
    the scheduler sees the scene localizer's publishers, so the run starts on a scheduler that gets every frame."""
    (domain,) = ros_domains(1)
    proc, log = _start(domain, tmp_path / "crop_scheduler.log", f"robot_geometry:={TWO_ARMS}")
    h = Harness(domain, inputs=False)
    try:
        up = h.spin_until(lambda: h.node.count_publishers(topics.SCHEDULER_DECISIONS) > 0)
        assert up, (tmp_path / "crop_scheduler.log").read_text()
        h.spin_until(lambda: False, 1.0)  # up, and time enough to have opened them
        assert all(h.node.count_publishers(t) == 0 for t in h.out_topics.values())
        h.open_inputs()
        assert h.linked(), (tmp_path / "crop_scheduler.log").read_text()
        h.velocity(T0_NS)
        h.spin_until(lambda: False, 0.2)
        h.frame(T0_NS, CROPS_AT_T0)  # both arms answered it
        assert proc.poll() is None
    finally:
        h.close()
        code = stop_process(proc)
        log.close()
    assert code == 0, (tmp_path / "crop_scheduler.log").read_text()


def test_a_one_arm_robot_is_refused_at_start(ros_domains, tmp_path):
    (domain,) = ros_domains(1)
    proc, log = _start(domain, tmp_path / "one_arm.log")  # robot_geometry '': spray_core's robot.yaml
    try:
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            stop_process(proc)
        log.close()
    text = (tmp_path / "one_arm.log").read_text()
    assert code == 2 and "named arms" in text, text
