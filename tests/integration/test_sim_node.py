"""The simulator node as a process: lockstep with an in-test acknowledger, rates in sim time, truth topics,
rejection of a bad command, clean exit; and a short realtime run.

Run: scripts/run.sh python -m pytest tests/integration/test_sim_node.py -q
"""

import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import qos, topics
from spray_core.ros.conversions import ns_to_stamp, stamp_to_ns
from spray_core.ros.process import child_env, stop_process

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "src" / "spray_sim" / "config" / "sim.yaml"
TRUTH = {
    "leaves": MarkerArray,
    "hand_features": MarkerArray,
    "base_pose": PoseStamped,
    "base_twist": TwistStamped,
    "nozzle": PointStamped,
    "spray_target": PointStamped,
    "spray_error": Vector3Stamped,
    "joint_states": JointState,
}


class Messages(defaultdict):
    """topic -> [(receipt wall time, msg)]; `published`: topic -> {header stamp ns: DDS source timestamp ns}."""

    def __init__(self):
        super().__init__(list)
        self.published = defaultdict(dict)


class Recorder(Node):
    """Records what the simulator publishes; in lockstep it answers each hand frame with a zero command."""

    def __init__(
        self,
        context,
        ack: bool,
        bad_command_at: int = -1,
        image_driven: bool = False,
        nozzle_frames: int = 0,
        future_at: int = -1,
        silent_after: int = 10**9,
        velocity=None,
    ):
        super().__init__("sim_test_recorder", context=context)
        self.image_driven = image_driven
        self.future_at = future_at  # the answer to this frame is stamped 100 s ahead (and nothing else is sent)
        self.silent_after = silent_after  # a control chain that dies after answering this many frames
        self.velocity = [0.0] * 4 if velocity is None else list(velocity)
        # a planner that opens the nozzle with its first `nozzle_frames` answers, then goes silent about it
        self.nozzle_frames = nozzle_frames
        self.nozzle_pub = self.create_publisher(Bool, topics.ROOT.NOZZLE, qos.COMMAND_QOS)
        # a second acknowledgement topic of another type with a header (read raw by the simulator), and one
        # without a header, which cannot acknowledge anything
        self.twist_ack = self.create_publisher(TwistStamped, "/sim_test/twist_ack", qos.COMMAND_QOS)
        self.bool_ack = self.create_publisher(Bool, "/sim_test/bool_ack", qos.COMMAND_QOS)
        self.msgs = Messages()
        self.ack = ack
        self.bad_command_at = bad_command_at
        self.cmd_pub = self.create_publisher(JointState, topics.ROOT.JOINT_VELOCITY_CMD, qos.COMMAND_QOS)
        self.create_subscription(Image, topics.ROOT.HAND_IMAGE, self._on_hand, qos.SENSOR_QOS)
        subs = [
            (Image, topics.SCENE_IMAGE, qos.SENSOR_QOS),
            (CameraInfo, topics.ROOT.HAND_INFO, qos.SENSOR_QOS),
            (CameraInfo, topics.SCENE_INFO, qos.SENSOR_QOS),
            # deep: the rate is checked on what arrives, and this test's process is slow on a busy machine
            (JointState, topics.ROOT.JOINT_STATES, qos.AUDIT_QOS),
            (Clock, topics.CLOCK, qos.CLOCK_QOS),
            (DiagnosticArray, topics.DIAGNOSTICS, qos.EVENT_QOS),
            (DiagnosticArray, topics.truth_topic("events"), qos.AUDIT_QOS),
        ]
        subs += [
            (t, topics.truth_topic(n), qos.LATCHED_QOS if n == "leaves" else qos.TRUTH_QOS) for n, t in TRUTH.items()
        ]
        for msg_type, topic, profile in subs:
            self.create_subscription(msg_type, topic, lambda m, info, t=topic: self._record(t, m, info), profile)

    def _record(self, topic, msg, info=None):
        self.msgs[topic].append((time.monotonic(), msg))
        if info is not None and hasattr(msg, "header"):
            self.msgs.published[topic][stamp_to_ns(msg.header.stamp)] = info["source_timestamp"]

    def _on_hand(self, msg: Image, info):
        self._record(topics.ROOT.HAND_IMAGE, msg, info)
        if not self.ack:
            return
        n = len(self.msgs[topics.ROOT.HAND_IMAGE])
        if n > self.silent_after:
            return
        if n == self.future_at:
            future = JointState(name=list(ACTIVE_JOINTS), velocity=self.velocity)
            future.header.stamp = ns_to_stamp(stamp_to_ns(msg.header.stamp) + 100 * 10**9)
            self.cmd_pub.publish(future)
            return
        if n == self.bad_command_at:
            bad = JointState(name=["waist", "elbow"], velocity=[0.0, float("nan")])
            bad.header.stamp = msg.header.stamp
            self.cmd_pub.publish(bad)
        if n <= self.nozzle_frames:
            self.nozzle_pub.publish(Bool(data=True))  # before the ack: it answers this frame
        velocity = list(self.velocity)
        if self.image_driven:  # a command that depends on the pixels: any change in what was seen shows
            img = np.frombuffer(msg.data, np.uint8)
            velocity = [0.4 * np.sin(float(img[::97].mean())), -0.2, 0.3 * np.cos(n / 7.0), 0.5]
        cmd = JointState(name=list(ACTIVE_JOINTS), velocity=velocity)
        cmd.header.stamp = msg.header.stamp
        self.cmd_pub.publish(cmd)
        twist = TwistStamped()
        twist.header.stamp = msg.header.stamp
        self.twist_ack.publish(twist)
        self.bool_ack.publish(Bool(data=True))


def run_simulator(
    domain_id: int,
    params: list[str],
    ack: bool,
    bad_command_at: int = -1,
    timeout: float = 40.0,
    image_driven: bool = False,
    nozzle_frames: int = 0,
    during=None,
    **recorder,
):
    """Run the simulator process against the Recorder; `during(proc, recorder)` is called while it runs."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = Recorder(context, ack, bad_command_at, image_driven, nozzle_frames, **recorder)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    cmd = [sys.executable, "-m", "spray_sim.sim_node", "--ros-args", "--params-file", str(SIM_YAML)]
    for p in params:
        cmd += ["-p", p]
    proc = subprocess.Popen(
        cmd, env=child_env(domain_id=domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if during is not None:
                during(proc, node)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:  # drain what is in flight
            executor.spin_once(timeout_sec=0.05)
        timed_out = proc.poll() is None
    finally:
        code = stop_process(proc, timeout=5.0)
        output = proc.stdout.read()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert not timed_out, f"simulator did not finish within {timeout} s:\n{output}"
    return code, output, node.msgs


def stamps(msgs, topic):
    return np.array([stamp_to_ns(m.header.stamp) for _, m in msgs[topic]], dtype=np.int64)


def event_log(msgs) -> list:
    """/sim/truth/events as [(kind, sim time s, values)]."""
    out = []
    for _, arr in msgs[topics.truth_topic("events")]:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            out.append((arr.header.frame_id, float(values["sim_time"]), values))
    return out


def diag_values(msgs, component):
    out = []
    for _, arr in msgs[topics.DIAGNOSTICS]:
        for st in arr.status:
            if st.name.endswith(component):
                out.append((st.message, {kv.key: kv.value for kv in st.values}))
    return out


@pytest.fixture(scope="module")
def lockstep_run(module_ros_domain):
    params = ["mode:=lockstep", "num_leaves:=2", "max_sim_time:=3.0", "seed:=1", "lockstep_timeout:=2.0"]
    return run_simulator(module_ros_domain, params, ack=True, bad_command_at=10, nozzle_frames=15)


def test_lockstep_exits_cleanly(lockstep_run):
    code, output, _ = lockstep_run
    assert code == 0, output
    assert "max_sim_time 3.000 s reached" in output


def test_clock_advances_to_the_end(lockstep_run):
    _, _, msgs = lockstep_run
    clock = np.array([stamp_to_ns(m.clock) for _, m in msgs[topics.CLOCK]])
    assert len(clock) > 300
    assert np.all(np.diff(clock) >= 0)
    assert clock[-1] == 3_000_000_000


def test_images_have_the_right_size_encoding_and_sim_rate(lockstep_run):
    _, _, msgs = lockstep_run
    for topic, (w, h, rate, frame) in {
        topics.ROOT.HAND_IMAGE: (640, 480, 30.0, topics.HAND_CAMERA_OPTICAL),
        topics.SCENE_IMAGE: (1296, 966, 10.0, topics.SCENE_CAMERA_OPTICAL),
    }.items():
        images = [m for _, m in msgs[topic]]
        assert len(images) == int(3.0 * rate) + 1, topic  # every frame of t = 0 ... 3 s, none lost
        for m in images[:: max(1, len(images) // 5)]:
            assert (m.width, m.height, m.encoding, m.step, len(m.data)) == (w, h, "rgb8", 3 * w, 3 * w * h)
            assert m.header.frame_id == frame
        periods = np.diff(stamps(msgs, topic)) * 1e-9
        assert np.allclose(periods, 1.0 / rate, atol=1e-6)
        img = np.frombuffer(images[-1].data, np.uint8).reshape(h, w, 3)
        assert img.std() > 5.0  # a rendered scene, not a blank frame
    info = msgs[topics.ROOT.HAND_INFO][0][1]
    assert info.width == 640 and info.k[0] == pytest.approx(566.0) and info.k[2] == pytest.approx(319.5)


def test_the_hand_image_leaves_before_the_scene_image_and_the_truth_of_its_instant(lockstep_run):
    """The control loop's input first: at an instant with a hand frame, a scene frame and the truth, the hand
    image is published (DDS source timestamp) before the scene image and the truth (sim_node._build_event)."""
    pub = lockstep_run[2].published
    hand, scene, truth = (pub[t] for t in (topics.ROOT.HAND_IMAGE, topics.SCENE_IMAGE, topics.truth_topic("base_pose")))
    both = sorted(set(hand) & set(scene) & set(truth))
    assert len(both) >= 20, f"only {len(both)} instants with a hand frame, a scene frame and the truth"
    assert all(hand[s] < scene[s] and hand[s] < truth[s] for s in both), [
        (s, scene[s] - hand[s], truth[s] - hand[s]) for s in both if not hand[s] < min(scene[s], truth[s])
    ][:5]


def test_joint_states_at_least_100_hz_sim_time(lockstep_run):
    _, _, msgs = lockstep_run
    st = stamps(msgs, topics.ROOT.JOINT_STATES)
    span = (st[-1] - st[0]) * 1e-9
    assert span > 2.9
    assert (len(st) - 1) / span >= 100.0
    m = msgs[topics.ROOT.JOINT_STATES][-1][1]
    assert tuple(m.name) == ACTIVE_JOINTS and len(m.position) == 4 and len(m.velocity) == 4


def test_truth_topics_present_and_stamped(lockstep_run):
    _, _, msgs = lockstep_run
    for name in TRUTH:
        topic = topics.truth_topic(name)
        assert msgs[topic], f"nothing on {topic}"
    leaves = msgs[topics.truth_topic("leaves")][-1][1]
    discs = [m for m in leaves.markers if m.ns == "leaves"]
    assert len(discs) == 2 and all(0.03 <= m.scale.x <= 0.06 for m in discs) and "h1=" in discs[0].text
    base = stamps(msgs, topics.truth_topic("base_pose"))
    assert len(base) >= 85 and base[-1] <= 3_000_000_000
    err = msgs[topics.truth_topic("spray_error")][-1][1]
    assert np.isfinite(err.vector.z)


def test_lockstep_answers_and_the_bad_command_is_rejected(lockstep_run):
    _, output, msgs = lockstep_run
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")]
    assert final, "no final status"
    values = final[-1]
    assert int(values["lockstep_timeouts"]) == 0
    assert int(values["rejected_commands"]) == 1
    assert int(values["commands"]) >= 85
    rejected = diag_values(msgs, ": commands")
    assert rejected and "rejected" in rejected[0][0]
    assert "rejected joint velocity command" in output


def test_the_nozzle_closes_itself_when_its_commands_stop(lockstep_run):
    """The recorder opened the nozzle with its first 15 answers (the last acting at 15/30 s + 10 ms of sim
    time), then sent no more nozzle commands: the simulator's deadman closes it 50 ms of sim time later, once,
    and says so on /diagnostics and /sim/truth/events (the closure at the deadline itself)."""
    _, _, msgs = lockstep_run
    closed = [v for msg, v in diag_values(msgs, ": commands") if msg.startswith("nozzle closed by its deadman")]
    assert len(closed) == 1, closed
    last_open_acts = 15 / 30 + 0.010
    assert last_open_acts + 0.05 < float(closed[0]["sim_time"]) < last_open_acts + 0.05 + 0.01
    events = event_log(msgs)
    assert ("nozzle_closed", pytest.approx(last_open_acts + 0.05, abs=1e-6)) in [(k, t) for k, t, _ in events]
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")]
    assert int(final[-1]["nozzle_deadman_closures"]) == 1


@pytest.mark.parametrize("observer, waits", [("sim_test_recorder", False), ("no_such_node", True)])
def test_startup_waits_for_the_named_observers(ros_domain, observer, waits):
    """`startup_wait_for_nodes`: the first frame only once the named node subscribes (this test's recorder
    does); a node that never comes is waited for `startup_timeout` and reported, and the run goes on. The timeout
    leaves discovery time on a busy machine (at 2 s both cases failed now and then in the full suite, passing on
    the rerun: discovery there is slower)."""
    params = [
        "mode:=lockstep",
        "num_leaves:=1",
        "max_sim_time:=0.5",
        "seed:=1",
        "startup_timeout:=6.0",
        f"startup_wait_for_nodes:=[{observer}]",
    ]
    code, output, msgs = run_simulator(ros_domain, params, ack=True)
    assert code == 0, output
    warned = any("startup" in m for m, _ in diag_values(msgs, "lockstep"))
    assert warned == waits, (observer, diag_values(msgs, "lockstep"))
    assert len(msgs[topics.ROOT.HAND_IMAGE]) >= 14  # the run happened either way


def test_lockstep_is_deterministic_with_image_driven_commands(ros_domain):
    """Two runs with the same seed and a graph whose commands depend on the pixels give the same arm motion:
    the lockstep gate (with the next frame computed while the graph answers) loses no determinism."""
    params = [
        "mode:=lockstep",
        "num_leaves:=2",
        "max_sim_time:=1.5",
        "seed:=3",
        "lockstep_timeout:=5.0",
        "publish_scene_camera:=false",
    ]
    runs = [run_simulator(ros_domain, params, ack=True, image_driven=True) for _ in range(2)]
    truth = []
    for code, output, msgs in runs:
        assert code == 0, output
        js = [m for _, m in msgs[topics.truth_topic("joint_states")]]
        truth.append(np.array([list(m.position) + list(m.velocity) for m in js]))
    assert truth[0].shape == truth[1].shape and len(truth[0]) >= 40
    assert np.ptp(truth[0][:, 0]) > 0.01  # the commands did move the arm
    assert np.array_equal(truth[0], truth[1])


def test_acks_from_any_stamped_topic_read_raw(ros_domains):
    """A TwistStamped ack topic is resolved from the graph and read raw; a Bool topic (no header) is refused
    on /diagnostics, so waiting for it times out every frame."""
    base = ["mode:=lockstep", "num_leaves:=2", "max_sim_time:=0.5", "publish_scene_camera:=false"]
    first, second = ros_domains(2)
    code, output, msgs = run_simulator(
        first, base + ['lockstep_ack_topics:=["/arm/joint_velocity_cmd", "/sim_test/twist_ack"]'], ack=True
    )
    assert code == 0, output
    assert "acks from /sim_test/twist_ack (geometry_msgs/msg/TwistStamped" in output
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")][-1]
    assert int(final["lockstep_timeouts"]) == 0 and int(final["hand_frames"]) == 16
    code, output, msgs = run_simulator(
        second,
        base + ['lockstep_ack_topics:=["/sim_test/bool_ack"]', "lockstep_timeout:=0.05", "startup_timeout:=3.0"],
        ack=True,
    )
    assert code == 0, output
    errors = [m for m, _ in diag_values(msgs, ": lockstep") if "cannot acknowledge" in m]
    assert errors and "std_msgs/Header" in errors[0]
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")][-1]
    assert int(final["lockstep_timeouts"]) == int(final["hand_frames"]) == 16


def test_realtime_mode_runs_on_the_wall_clock(ros_domain):
    # 4 s: in realtime nothing waits for this test's subscription to match; on a loaded machine discovery took
    # longer than a 1.5 s run once (0 frames received), so at least 30 of the 120 frames must arrive
    params = ["mode:=realtime", "num_leaves:=2", "max_sim_time:=4.0", "publish_scene_camera:=false"]
    t0 = time.time_ns()
    code, output, msgs = run_simulator(ros_domain, params, ack=False, timeout=30.0)
    assert code == 0, output
    assert not msgs[topics.CLOCK]
    st = stamps(msgs, topics.ROOT.HAND_IMAGE)
    assert len(st) >= 30
    assert abs(st[0] - t0) < 20e9  # wall-clock stamps
    wall = np.array([t for t, _ in msgs[topics.ROOT.HAND_IMAGE]])
    # sim time follows the wall clock: the stamps advance as fast as the frames arrive
    assert (st[-1] - st[0]) * 1e-9 == pytest.approx(wall[-1] - wall[0], abs=0.3)
    assert not msgs[topics.SCENE_IMAGE]


def test_a_future_stamped_command_is_rejected_and_acknowledges_nothing(ros_domain):
    """The answer to frame 10 is stamped 100 s ahead: rejected, it acknowledges no frame (before: it opened the
    gate for every later frame, whose commands then all came late); frame 10 times out, the arm is stopped,
    and the run goes on in lockstep."""
    params = [
        "mode:=lockstep",
        "num_leaves:=1",
        "max_sim_time:=1.0",
        "seed:=1",
        "lockstep_timeout:=0.3",
        "publish_scene_camera:=false",
    ]
    code, output, msgs = run_simulator(ros_domain, params, ack=True, future_at=10)
    assert code == 0, output
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")][-1]
    assert int(final["rejected_commands"]) == 1, final
    assert int(final["lockstep_timeouts"]) == 1 and int(final["lockstep_halts"]) == 1, final
    assert int(final["late_commands"]) == 0, final
    rejected = [m for m, _ in diag_values(msgs, ": commands") if "in the future" in m]
    assert rejected, diag_values(msgs, ": commands")
    assert [k for k, _, _ in event_log(msgs)].count("arm_halt") == 1


def test_a_silent_control_chain_stops_the_arm_and_closes_the_nozzle_at_the_first_timeout(ros_domain):
    """The chain moves the arm with the nozzle open for 20 frames, then dies: at the first lockstep timeout the
    simulator halts the arm and closes the nozzle, within 50 ms of sim time after the last command acted, and the
    arm comes to rest within its braking time (from 0.3 rad/s, with its deceleration limits and motor lag) + 50 ms."""
    from spray_sim.arm_dynamics import ArmDynamics

    braking = ArmDynamics(np.zeros(4)).braking_time(np.array([0.3, -0.3, 0.3, 0.3]))
    params = [
        "mode:=lockstep",
        "num_leaves:=1",
        "max_sim_time:=1.2",
        "seed:=1",
        "lockstep_timeout:=0.3",
        "publish_scene_camera:=false",
    ]
    code, output, msgs = run_simulator(
        ros_domain, params, ack=True, nozzle_frames=20, silent_after=20, velocity=[0.3, -0.3, 0.3, 0.3]
    )
    assert code == 0, output
    last_acts = 19 / 30 + 1 / 30 + 0.010  # the 20th answer (frame stamped 19/30 s) acts a frame + 10 ms later
    events = event_log(msgs)
    kinds = [k for k, _, _ in events]
    assert "arm_halt" in kinds and "nozzle_closed" in kinds, events
    t_halt = next(t for k, t, _ in events if k == "arm_halt")
    t_closed = next(t for k, t, _ in events if k == "nozzle_closed")
    t_rest = next(t for k, t, _ in events if k == "arm_rest" and t >= t_halt)
    assert last_acts < t_halt <= last_acts + 0.05, (t_halt, last_acts)
    assert last_acts < t_closed <= last_acts + 0.05, (t_closed, last_acts)
    assert t_rest - t_halt <= braking + 0.05, (t_halt, t_rest, braking)
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")][-1]
    assert int(final["lockstep_halts"]) == int(final["lockstep_timeouts"]) >= 1, final


def test_realtime_keeps_the_wall_clock_through_a_stall_of_its_own_process(ros_domain):
    """SIGSTOP of the simulator for 0.4 s: when it runs again it integrates the whole interval, drops the frames
    it could not produce in time (their successors were due), reports the stall at ERROR, and its sim time is
    the wall clock's again: the run of 3 s of sim time ends about 3 s after it started."""
    import signal

    state = {"stopped": None}

    def stall(proc, recorder):
        if state["stopped"] is None and len(recorder.msgs[topics.ROOT.HAND_IMAGE]) >= 30:  # a second into the run
            proc.send_signal(signal.SIGSTOP)
            state["stopped"] = time.monotonic()
        elif state["stopped"] and state["stopped"] > 0 and time.monotonic() - state["stopped"] > 0.4:
            proc.send_signal(signal.SIGCONT)
            state["stopped"] = -1.0

    params = ["mode:=realtime", "num_leaves:=1", "max_sim_time:=4.0", "publish_scene_camera:=false"]
    code, output, msgs = run_simulator(ros_domain, params, ack=False, timeout=40.0, during=stall)
    assert code == 0, output
    assert state["stopped"] == -1.0, "the stall was not injected"
    final = [v for msg, v in diag_values(msgs, ": simulator") if msg.startswith("finished")][-1]
    assert int(final["stalls"]) >= 1 and float(final["longest_stall_ms"]) >= 350.0, final
    assert int(final["hand_frames_dropped"]) >= 10, final  # 0.4 s at 30 Hz, less the newest one
    assert float(final["real_time_factor"]) > 0.97, final  # sim time kept up with the wall clock
    errors = [m for m, _ in diag_values(msgs, ": realtime") if m.startswith("simulator stalled")]
    assert errors, diag_values(msgs, ": realtime")
    levels = [st.level for _, arr in msgs[topics.DIAGNOSTICS] for st in arr.status if st.name.endswith(": realtime")]
    assert DiagnosticStatus.ERROR in levels
    st = stamps(msgs, topics.ROOT.HAND_IMAGE)
    gaps = np.diff(st) * 1e-9
    assert gaps.max() > 0.35, gaps.max()  # the frames of the stall were never rendered: no backlog of old frames
