"""The perception nodes as processes: (a) every kind of bad image / camera_info is rejected with a
/diagnostics status and the node keeps answering good frames; (b) lockstep with the simulator, accuracy
against /sim/truth/... (a missing install fails the test: the suite runs on the built workspace).

Each test runs its nodes with a ROS_DOMAIN_ID of its own (the conftest's `ros_domain` fixture) and localhost discovery.
"""

from __future__ import annotations

import array
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import TwistWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

import spray_interfaces.msg as spray_msgs  # noqa: E402
from spray_core.robot import RobotGeometry  # noqa: E402
from spray_core.ros import qos, topics  # noqa: E402
from spray_core.ros.conversions import array_to_image, camera_to_camera_info, ns_to_stamp  # noqa: E402
from spray_core.ros.process import child_env, stop_process  # noqa: E402
from spray_core.scene import Leaf, leaf_outline  # noqa: E402
from spray_perception import synthetic as syn  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros2_ws" / "install"
PARAMS = ROOT / "src" / "spray_perception" / "config" / "perception.yaml"


def _script(package: str, name: str) -> Path | None:
    p = INSTALL / package / "lib" / package / name
    return p if p.is_file() and os.access(p, os.X_OK) else None


class Proc:
    """A node process with SIGTERM-then-SIGKILL cleanup and its output kept for the failure message."""

    def __init__(self, cmd, domain: int, log_path: Path):
        self.log_path = log_path
        self.log = open(log_path, "w")
        self.p = subprocess.Popen(
            cmd,
            env=child_env(domain, PYTHONUNBUFFERED=1),
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def alive(self) -> bool:
        return self.p.poll() is None

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text()

    def stop(self, timeout: float = 5.0) -> int:
        code = stop_process(self.p, timeout)
        self.log.close()
        return code


class Harness:
    """A test-side node on a private domain: publishers, subscribers, and spin-until helpers."""

    def __init__(self, domain: int, name: str):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diagnostics: list[DiagnosticStatus] = []
        self.node.create_subscription(
            DiagnosticArray,
            topics.DIAGNOSTICS,
            lambda m: self.diagnostics.extend(m.status),
            qos.EVENT_QOS,
        )

    def linked(self, pubs, answers=(), timeout: float = 20.0) -> bool:
        """Each of our publishers matched and each answer topic published to us, then a moment more: a writer
        can see its reader before the reader knows the writer, and a best-effort frame sent then is dropped
        (CI: a scene frame unanswered 15 s)."""
        ok = self.spin_until(
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs)
                and all(self.node.count_publishers(t) > 0 for t in answers)
            ),
            timeout,
        )
        self.spin_until(lambda: False, 0.3)
        return ok

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.02)
        return cond()

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _diag_since(h: Harness, start: int, level: int, *words: str) -> DiagnosticStatus | None:
    for s in h.diagnostics[start:]:
        lvl = s.level[0] if isinstance(s.level, bytes) else int(s.level)
        if lvl == level and all(w.lower() in s.message.lower() for w in words):
            return s
    return None


def _bad_images(good: Image):
    """(label, message, words the diagnostics must contain) for every kind of malformed image."""

    def clone(**changes) -> Image:
        m = Image()
        m.header.frame_id = good.header.frame_id
        m.height, m.width, m.encoding, m.step = good.height, good.width, good.encoding, good.step
        m.is_bigendian = 0
        m.data = good.data
        for k, v in changes.items():
            setattr(m, k, v)
        return m

    data = bytes(good.data)
    return [
        ("encoding", clone(encoding="16UC1"), ("encoding", "16UC1")),
        ("mono8", clone(encoding="mono8", step=good.width), ("mono8",)),
        ("width", clone(width=good.width + 10), ("step",)),
        ("height", clone(height=good.height + 3), ("truncated",)),
        ("step", clone(step=good.step + 4), ("truncated",)),
        ("empty", clone(data=array.array("B")), ("empty",)),
        ("truncated", clone(data=array.array("B", data[: len(data) // 2])), ("truncated",)),
        ("too long", clone(data=array.array("B", data + b"\0" * 7)), ("disagrees",)),
        ("zero size", clone(width=0, height=0, step=0, data=array.array("B")), ("zero size",)),
    ]


def _bad_infos(good: CameraInfo):
    def clone(k=None, d=None, width=None) -> CameraInfo:
        m = CameraInfo()
        m.header = good.header
        m.width, m.height = width if width is not None else good.width, good.height
        m.distortion_model = good.distortion_model
        m.k = k if k is not None else good.k
        m.d = d if d is not None else good.d
        m.r, m.p = good.r, good.p
        return m

    k_nan = list(good.k)
    k_nan[0] = math.nan
    k_inf = list(good.k)
    k_inf[5] = math.inf
    return [
        ("K NaN", clone(k=k_nan), ("non-finite",)),
        ("K inf", clone(k=k_inf), ("non-finite",)),
        ("K zero", clone(k=[0.0] * 9), ("zeros",)),
        ("D NaN", clone(d=[math.nan] * 5), ("non-finite",)),
        ("D length", clone(d=[0.1, 0.0, 0.0, 0.0]), ("needs 5 coefficients",)),
        ("zero width", clone(width=0), ("size",)),
    ]


def _start_node(tmp_path, script: str, domain: int) -> Proc:
    exe = _script("spray_perception", script)
    if exe is None:
        pytest.fail(f"{script} console script not installed in {INSTALL} (run `make setup`)")
    return Proc([str(exe), "--ros-args", "--params-file", str(PARAMS)], domain, tmp_path / f"{script}.log")


def _run_bad_input_sequence(
    h: Harness,
    proc: Proc,
    image_topic: str,
    info_topic: str,
    good_img: Image,
    good_info: CameraInfo,
    answered,
    node_name: str,
    missing_info_level: int,
):
    img_pub = h.node.create_publisher(Image, image_topic, qos.SENSOR_QOS)
    info_pub = h.node.create_publisher(CameraInfo, info_topic, qos.SENSOR_QOS)
    assert h.spin_until(lambda: img_pub.get_subscription_count() > 0 and info_pub.get_subscription_count() > 0, 20.0), (
        f"node did not subscribe:\n{proc.output()}"
    )
    stamp_ns = [1_000_000_000]

    def send(msg: Image) -> int:
        stamp_ns[0] += 33_000_000
        msg.header.stamp = ns_to_stamp(stamp_ns[0])
        img_pub.publish(msg)
        return stamp_ns[0]

    # A frame before any camera_info: reported (the scene localizer cannot back-project without intrinsics).
    start = len(h.diagnostics)
    send(good_img)
    assert h.spin_until(lambda: _diag_since(h, start, missing_info_level, "no camera_info") is not None, 10.0), (
        f"no 'no camera_info' status:\n{[s.message for s in h.diagnostics]}\n{proc.output()}"
    )
    info_pub.publish(good_info)
    assert h.spin_until(lambda: _diag_since(h, start, DiagnosticStatus.OK[0], "camera_info accepted") is not None, 10.0)
    t = send(good_img)
    assert h.spin_until(lambda: answered(t), 10.0), f"no answer to a good frame:\n{proc.output()}"

    for label, bad, words in _bad_images(good_img):
        start = len(h.diagnostics)
        send(bad)
        ok = h.spin_until(
            lambda w=words, st=start: _diag_since(h, st, DiagnosticStatus.ERROR[0], "image rejected", *w) is not None,
            10.0,
        )
        assert ok, (
            f"{label}: no diagnostics error with {words}: {[s.message for s in h.diagnostics[start:]]}\n{proc.output()}"
        )
        assert proc.alive(), f"{node_name} died on a bad image ({label}):\n{proc.output()}"
    for label, bad, words in _bad_infos(good_info):
        start = len(h.diagnostics)
        info_pub.publish(bad)
        ok = h.spin_until(
            lambda w=words, st=start: (
                _diag_since(h, st, DiagnosticStatus.ERROR[0], "camera_info rejected", *w) is not None
            ),
            10.0,
        )
        assert ok, f"{label}: no diagnostics error with {words}: {[s.message for s in h.diagnostics[start:]]}"
        assert proc.alive(), f"{node_name} died on a bad camera_info ({label}):\n{proc.output()}"
        # Still answers good frames with the last good intrinsics.
        t = send(good_img)
        assert h.spin_until(lambda t=t: answered(t), 10.0), f"no answer after a bad camera_info ({label})"
    # The status names the node, and the log says why.
    assert any(node_name in s.name for s in h.diagnostics)
    t = send(good_img)
    assert h.spin_until(lambda: answered(t), 10.0), f"{node_name} stopped answering:\n{proc.output()}"
    assert proc.alive()
    out = proc.output()
    assert "image rejected" in out and "camera_info rejected" in out


def test_moment_extractor_rejects_bad_input_and_keeps_running(ros_domain, tmp_path):
    domain = ros_domain
    proc = _start_node(tmp_path, "moment_extractor", domain)
    h = Harness(domain, "bad_input_hand")
    try:
        features = []
        h.node.create_subscription(spray_msgs.MomentFeatures, topics.ROOT.FEATURES, features.append, qos.COMMAND_QOS)
        cam = syn.hand_camera()
        pose = syn.down_looking_pose(0.0, 0.0, 0.3)
        leaf = Leaf(leaf_outline(0.05, np.random.default_rng(1)), np.array([0.01, -0.01, 0.0]))
        good = array_to_image(
            syn.render_rgb(cam, pose, [leaf], np.random.default_rng(2), noise_sigma=3.0),
            "rgb8",
            frame_id=topics.HAND_CAMERA_OPTICAL,
        )
        info = camera_to_camera_info(cam, frame_id=topics.HAND_CAMERA_OPTICAL)
        ok_status = spray_msgs.MomentFeatures.STATUS_OK

        def answered(t_ns: int) -> bool:
            return any(
                f.header.stamp.sec * 10**9 + f.header.stamp.nanosec == t_ns and f.status == ok_status for f in features
            )

        _run_bad_input_sequence(
            h,
            proc,
            topics.ROOT.HAND_IMAGE,
            topics.ROOT.HAND_INFO,
            good,
            info,
            answered,
            "moment_extractor",
            DiagnosticStatus.WARN[0],
        )
        # Every frame is answered, the rejected ones with an explicit NO_TARGET and their own header.
        no_target = [f for f in features if f.status == spray_msgs.MomentFeatures.STATUS_NO_TARGET]
        assert len(no_target) >= len(_bad_images(good))
        good_f = [f for f in features if f.status == ok_status]
        assert all(f.header.frame_id == topics.HAND_CAMERA_OPTICAL for f in good_f)
        assert len({f.blob_id for f in good_f}) == 1 and good_f[0].blob_id > 0
        assert all(f.image_width == 640 and f.image_height == 480 for f in good_f)
    finally:
        h.close()
        proc.stop()


def test_scene_localizer_rejects_bad_input_and_keeps_running(ros_domain, tmp_path):
    domain = ros_domain
    proc = _start_node(tmp_path, "scene_localizer", domain)
    h = Harness(domain, "bad_input_scene")
    try:
        crops, vels = [], []
        h.node.create_subscription(spray_msgs.CropArray, topics.CROPS, crops.append, qos.COMMAND_QOS)
        h.node.create_subscription(TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, vels.append, qos.COMMAND_QOS)
        cam = syn.scene_camera()
        geometry = RobotGeometry.load()  # the node reads the same file
        base_from_cam = geometry.base_from_scene_camera
        leaves = [
            Leaf(leaf_outline(0.05, np.random.default_rng(3)), np.array([x, geometry.row_y, 0.125])) for x in (0.8, 1.3)
        ]
        good = array_to_image(
            syn.render_rgb(cam, base_from_cam, leaves, np.random.default_rng(4), noise_sigma=3.0),
            "rgb8",
            frame_id="scene_camera_optical",
        )
        info = camera_to_camera_info(cam, frame_id="scene_camera_optical")

        def answered(t_ns: int) -> bool:
            return any(c.header.stamp.sec * 10**9 + c.header.stamp.nanosec == t_ns for c in crops) and any(
                v.header.stamp.sec * 10**9 + v.header.stamp.nanosec == t_ns for v in vels
            )

        _run_bad_input_sequence(
            h,
            proc,
            topics.SCENE_IMAGE,
            topics.SCENE_INFO,
            good,
            info,
            answered,
            "scene_localizer",
            DiagnosticStatus.ERROR[0],
        )
        assert all(c.header.frame_id == topics.BASE_LINK for c in crops)
        # The static scene: two crops confirmed, on the canopy plane where they were rendered.
        last = crops[-1]
        assert len(last.crops) == 2
        for c in last.crops:
            err = min(math.hypot(c.position.x - lf.position[0], c.position.y - lf.position[1]) for lf in leaves)
            assert err < 0.005
        assert abs(vels[-1].twist.twist.linear.x) < 0.005  # the platform stood still
    finally:
        h.close()
        proc.stop()


# ----------------------------------------------------------------------------------------------------------
# (b) lockstep with the simulator


LOCKSTEP_SCENARIO = """
# Perception accuracy run: the default scenario's leaves, soil, cameras, noise and blur, with the
# disturbances a fixed-plane scene localizer cannot know turned down: one canopy height (the localizer's
# canopy_height), no jolts; and a speed step 0.12 -> 0.28 m/s at t = 2 s.
row:
  num_leaves: 6
  first_leaf_x: 0.40
  canopy_height: [0.125, 0.125]
platform:
  speed_profile:
    type: steps
    knots: [[0.0, 0.12], [2.0, 0.28]]
  jolts:
    enabled: false
"""

SIM_PARAMS = """
simulator:
  ros__parameters:
    mode: lockstep
    scenario_file: "{scenario}"
    seed: 7
    max_sim_time: {t_end}
    lockstep_ack_topics: ["/perception/features", "{test_ack}"]
    lockstep_timeout: 10.0
    startup_timeout: 30.0
"""


def _ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def test_lockstep_with_simulator_accuracy_against_truth(ros_domain, tmp_path):
    sim_exe = _script("spray_sim", "simulator")
    if sim_exe is None:
        pytest.fail(f"the simulator node is not installed ({INSTALL}/spray_sim/lib/spray_sim/simulator missing)")
    for script in ("moment_extractor", "scene_localizer"):
        if _script("spray_perception", script) is None:
            pytest.fail(f"{script} console script not installed (run `make setup`)")
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from visualization_msgs.msg import MarkerArray

    from spray_core import transforms as tf

    domain, t_end, t_step = ros_domain, 4.0, 2.0
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(LOCKSTEP_SCENARIO)
    sim_params = tmp_path / "sim.yaml"
    test_ack = "/test/perception_truth_ready"
    sim_params.write_text(SIM_PARAMS.format(scenario=scenario, t_end=t_end, test_ack=test_ack))

    h = Harness(domain, "lockstep_perception")
    procs = []
    try:
        # AUDIT_QOS (deep history): this test's executor handles large truth marker arrays and falls behind for
        # moments on a loaded machine; with depth 10 a features message was once lost in CI (1 of 120).
        features, crops, vels, hand_truth, poses, twists, leaves = {}, [], [], {}, {}, {}, []
        h.node.create_subscription(
            spray_msgs.MomentFeatures,
            topics.ROOT.FEATURES,
            lambda m: features.__setitem__(_ns(m.header.stamp), m),
            qos.AUDIT_QOS,
        )
        h.node.create_subscription(spray_msgs.CropArray, topics.CROPS, crops.append, qos.AUDIT_QOS)
        h.node.create_subscription(TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, vels.append, qos.AUDIT_QOS)

        def on_hand_truth(m):
            if m.markers:
                hand_truth[_ns(m.markers[0].header.stamp)] = [k for k in m.markers if k.action == k.ADD]

        h.node.create_subscription(MarkerArray, topics.truth_topic("hand_features"), on_hand_truth, qos.AUDIT_QOS)
        h.node.create_subscription(
            PoseStamped,
            topics.truth_topic("base_pose"),
            lambda m: poses.__setitem__(_ns(m.header.stamp), m),
            qos.AUDIT_QOS,
        )
        h.node.create_subscription(
            TwistStamped,
            topics.truth_topic("base_twist"),
            lambda m: twists.__setitem__(_ns(m.header.stamp), m),
            qos.AUDIT_QOS,
        )
        h.node.create_subscription(MarkerArray, topics.truth_topic("leaves"), leaves.append, qos.LATCHED_QOS)
        truth_subs = [s for s in h.node.subscriptions if topics.TRUTH_PREFIX in s.topic_name]
        # The simulator runs faster than real time and does not wait for truth subscribers: this test is a
        # second lockstep ack topic that acknowledges each frame (the newest /clock: the simulator refuses an ack
        # stamped after its newest published frame) once all its truth subscriptions are matched, so the first
        # frames' truth is not lost to discovery.
        from geometry_msgs.msg import PointStamped
        from rosgraph_msgs.msg import Clock

        ack_pub = h.node.create_publisher(PointStamped, test_ack, qos.COMMAND_QOS)
        newest = {}

        def ack_when_ready():
            if "clock" in newest and all(s.get_publisher_count() > 0 for s in truth_subs):
                ack = PointStamped()
                ack.header.stamp = newest["clock"]
                ack_pub.publish(ack)

        def on_clock(msg):
            newest["clock"] = msg.clock
            ack_when_ready()

        h.node.create_subscription(Clock, topics.CLOCK, on_clock, qos.CLOCK_QOS)
        h.node.create_timer(0.05, ack_when_ready)

        for script in ("moment_extractor", "scene_localizer"):
            procs.append(_start_node(tmp_path, script, domain))
        assert h.spin_until(
            lambda: h.node.count_publishers(topics.ROOT.FEATURES) > 0 and h.node.count_publishers(topics.CROPS) > 0,
            20.0,
        )
        sim = Proc([str(sim_exe), "--ros-args", "--params-file", str(sim_params)], domain, tmp_path / "sim.log")
        procs.append(sim)
        finished = h.spin_until(lambda: not sim.alive(), 150.0)
        h.spin_until(lambda: False, 1.0)  # drain the last messages
        assert finished, f"the simulator did not finish in time:\n{sim.output()[-3000:]}"
        assert sim.p.returncode == 0, sim.output()[-3000:]
        for p in procs[:2]:
            assert p.alive(), p.output()[-3000:]

        # Every hand frame was answered (lockstep acks), with the frame's own stamp: the frames whose truth this
        # test received (it acknowledges frames only once its truth subscriptions are matched) all have
        # features. A few of the very first feature messages may go by before this test's subscription matched.
        assert len(features) >= 0.9 * t_end * 30, f"{len(features)} feature messages for a {t_end} s run"
        assert len(hand_truth) > 0.9 * t_end * 30, f"{len(hand_truth)} truth messages for a {t_end} s run"
        missing = [t for t in hand_truth if t not in features]
        assert not missing, f"{len(missing)} hand frames without features"

        # (1) Moment features against the exact projected moments of the fully visible leaf.
        errs = []
        for t, truth in hand_truth.items():
            f = features[t]
            full = [k for k in truth if k.scale.z > 0.5]
            if len(truth) != 1 or len(full) != 1 or f.status != spray_msgs.MomentFeatures.STATUS_OK:
                continue
            k = full[0].pose.position
            errs.append((math.hypot(f.xg - k.x, f.yg - k.y), abs(f.size / k.z - 1.0)))
        print(
            f"hand frames with one fully visible leaf: {len(errs)}; max centroid error "
            f"{max(e for e, _ in errs) if errs else float('nan'):.3f} px, max size error "
            f"{max(s for _, s in errs) if errs else float('nan'):.4f}"
        )
        assert len(errs) >= 5, "the leaves did not pass under the eye-in-hand camera"
        assert max(e for e, _ in errs) < 2.0
        assert max(s for _, s in errs) < 0.02

        # (2) Crop positions in base_link against the leaves (odom) seen from the true base pose.
        assert leaves, "no /sim/truth/leaves"
        leaf_pts = np.array(
            [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in leaves[-1].markers if m.ns == "leaves"]
        )
        pos_err = []
        for arr in crops:
            t = _ns(arr.header.stamp)
            if t not in poses:
                continue
            p = poses[t].pose
            world_from_base = tf.make_transform(_quat_matrix(p.orientation), (p.position.x, p.position.y, p.position.z))
            truth_base = tf.apply(tf.invert(world_from_base), leaf_pts)
            for c in arr.crops:
                if _ns(c.last_seen) != t:
                    continue  # coasting prediction, not a measurement of this frame
                xyz = np.array([c.position.x, c.position.y, c.position.z])
                pos_err.append(float(np.min(np.linalg.norm(truth_base - xyz, axis=1))))
        print(f"crop measurements: {len(pos_err)}; max position error {max(pos_err) * 1e3:.2f} mm")
        assert len(pos_err) > 20
        assert max(pos_err) < 0.010

        # (3) Platform speed: within 3 % before the step and from 1 s after it.
        speed_err = []
        for v in vels:
            t = _ns(v.header.stamp)
            if t not in twists:
                continue
            ts = t * 1e-9
            if 1.0 <= ts < t_step or ts >= t_step + 1.0:
                true_v = twists[t].twist.linear.x
                speed_err.append(abs(v.twist.twist.linear.x / true_v - 1.0))
        print(f"speed checks: {len(speed_err)}; max relative error {max(speed_err):.4f}")
        assert len(speed_err) >= 15
        assert max(speed_err) < 0.03
    finally:
        h.close()
        for p in reversed(procs):
            p.stop()


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# Real cameras' inputs: compressed transport, camera encodings, a calibrated lens -----------------------------


def _distorted_hand_frames(count: int):
    """`count` frames of the simulator's renderer through a distorting hand lens, each with one fully visible leaf,
    with their exact ideal-pinhole features (the ground truth), and the lens."""
    from spray_sim import scenario, simulation

    lens_over = {"cameras": {"hand": {"distortion": [-0.28, 0.09, 0.0012, -0.0008, -0.012]}}}
    over = {
        "row": {"num_leaves": 2, "first_leaf_x": 0.30},
        "platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.15}},
        **lens_over,
    }
    sc = scenario.load_scenario(None, seed=3, overrides=over)
    sim = simulation.Simulation(sc, simulation.SimConfig(publish_scene_camera=False))
    frames = []
    while sim.t < 2.0 and len(frames) < count:
        _, events = sim.advance()
        if "hand" not in events:
            continue
        truth = sim.hand_features_truth()
        # the leaf passes 190 px left of the centre, where the lens moves it by many pixels; clear of the border
        if len(truth) == 1 and truth[0].fully_visible and 150 < truth[0].features.yg < 340:
            frames.append((sim.render("hand"), truth[0].features))
    assert len(frames) == count, f"only {len(frames)} frames with one fully visible leaf clear of the border"
    return frames, sc.hand.lens


def _bayer_rggb(rgb: np.ndarray) -> Image:
    """The ROS bayer_rggb8 mosaic of an RGB image (top-left cell R G / G B)."""
    m = np.empty(rgb.shape[:2], np.uint8)
    m[0::2, 0::2], m[0::2, 1::2] = rgb[0::2, 0::2, 0], rgb[0::2, 1::2, 1]
    m[1::2, 0::2], m[1::2, 1::2] = rgb[1::2, 0::2, 1], rgb[1::2, 1::2, 2]
    msg = Image(encoding="bayer_rggb8", width=rgb.shape[1], height=rgb.shape[0], step=rgb.shape[1])
    msg.data = array.array("B", m.tobytes())
    return msg


@pytest.mark.parametrize("transport", ["compressed", "raw"])
def test_moment_extractor_on_a_distorting_camera(ros_domain, tmp_path, transport):
    """The moment extractor with `image_transport` compressed (PNG and JPEG frames of the simulator's renderer on
    /hand_camera/image_raw/compressed) or raw (the same frames as a bayer_rggb8 mosaic), from a camera with a
    plumb_bob lens whose camera_info carries D: the features agree with the ideal pinhole's exact ones."""
    from sensor_msgs.msg import CompressedImage

    from spray_core.ros.compressed_image import compress_image, compressed_topic

    frames, lens = _distorted_hand_frames(4)
    exe = _script("spray_perception", "moment_extractor")
    if exe is None:
        pytest.fail(f"moment_extractor console script not installed in {INSTALL} (run `make setup`)")
    cmd = [str(exe), "--ros-args", "--params-file", str(PARAMS), "-p", f"image_transport:={transport}"]
    proc = Proc(cmd, ros_domain, tmp_path / "moment_extractor.log")
    h = Harness(ros_domain, f"camera_inputs_{transport}")
    try:
        features = {}
        h.node.create_subscription(
            spray_msgs.MomentFeatures, topics.ROOT.FEATURES, lambda f: features.setdefault(_ns(f.header.stamp), f), 10
        )
        if transport == "compressed":
            img_pub = h.node.create_publisher(CompressedImage, compressed_topic(topics.ROOT.HAND_IMAGE), qos.SENSOR_QOS)
        else:
            img_pub = h.node.create_publisher(Image, topics.ROOT.HAND_IMAGE, qos.SENSOR_QOS)
        info_pub = h.node.create_publisher(CameraInfo, topics.ROOT.HAND_INFO, qos.SENSOR_QOS)
        assert h.linked([img_pub, info_pub], [topics.ROOT.FEATURES])
        info = camera_to_camera_info(lens.camera, frame_id=topics.HAND_CAMERA_OPTICAL, lens=lens)
        assert len(info.d) == 5 and any(info.d)
        start = len(h.diagnostics)
        info_pub.publish(info)
        assert h.spin_until(lambda: _diag_since(h, start, DiagnosticStatus.OK[0], "rectified") is not None, 10.0), (
            f"distorted camera_info not accepted: {[s.message for s in h.diagnostics[start:]]}\n{proc.output()}"
        )
        errors = []
        for i, (rgb, truth) in enumerate(frames):
            stamp = ns_to_stamp(1_000_000_000 + i * 33_000_000)
            if transport == "compressed":
                msg = compress_image(array_to_image(rgb, "rgb8", stamp=stamp), "png" if i % 2 else "jpeg")
            else:
                msg = _bayer_rggb(rgb)
                msg.header.stamp = stamp
            img_pub.publish(msg)
            key = _ns(stamp)
            assert h.spin_until(lambda k=key: k in features, 10.0), f"frame {i} unanswered:\n{proc.output()}"
            f = features[key]
            assert f.status == spray_msgs.MomentFeatures.STATUS_OK, (i, f.status)
            errors.append((math.hypot(f.xg - truth.xg, f.yg - truth.yg), abs(f.size / truth.size - 1.0)))
        worst_c, worst_s = np.max(errors, axis=0)
        print(f"{transport}: max centroid error {worst_c:.2f} px, size {worst_s:.2%} over {len(errors)} frames")
        assert worst_c < 2.0 and worst_s < 0.02, errors
        assert proc.alive(), proc.output()
    finally:
        h.close()
        proc.stop()


def test_scene_localizer_on_compressed_frames_of_a_distorting_camera(ros_domain, tmp_path):
    """The scene localizer with `image_transport: compressed`: PNG frames of the simulator's scene camera behind a
    plumb_bob lens (camera_info with D) give crops within 10 mm of the leaves' true positions (flat leaves on the
    canopy plane)."""
    from sensor_msgs.msg import CompressedImage

    from spray_core import transforms as tf
    from spray_core.ros.compressed_image import compress_image, compressed_topic
    from spray_sim import scenario, simulation

    canopy = 0.125  # perception.yaml's canopy_height
    over = {
        "row": {"canopy_height": [canopy, canopy], "num_leaves": 4, "first_leaf_x": 0.8, "max_tilt": 0.0},
        "platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.2}},
        "cameras": {"scene": {"distortion": [-0.2, 0.05, 0.0, 0.0, 0.0]}},
    }
    sc = scenario.load_scenario(None, seed=3, overrides=over)
    sim = simulation.Simulation(sc, simulation.SimConfig(render_hand=False))
    exe = _script("spray_perception", "scene_localizer")
    if exe is None:
        pytest.fail(f"scene_localizer console script not installed in {INSTALL} (run `make setup`)")
    cmd = [str(exe), "--ros-args", "--params-file", str(PARAMS), "-p", "image_transport:=compressed"]
    proc = Proc(cmd, ros_domain, tmp_path / "scene_localizer.log")
    h = Harness(ros_domain, "camera_inputs_scene")
    try:
        crops = {}
        h.node.create_subscription(
            spray_msgs.CropArray, topics.CROPS, lambda m: crops.setdefault(_ns(m.header.stamp), m), 10
        )
        img_pub = h.node.create_publisher(CompressedImage, compressed_topic(topics.SCENE_IMAGE), qos.SENSOR_QOS)
        info_pub = h.node.create_publisher(CameraInfo, topics.SCENE_INFO, qos.SENSOR_QOS)
        assert h.linked([img_pub, info_pub], [topics.CROPS])
        info = camera_to_camera_info(sc.scene.camera, frame_id=topics.SCENE_CAMERA_OPTICAL, lens=sc.scene.lens)
        errors = []
        while sim.t < 1.5:
            t_ns, events = sim.advance()
            if "scene" not in events:
                continue
            stamp = ns_to_stamp(t_ns)
            info.header.stamp = stamp
            info_pub.publish(info)
            img_pub.publish(compress_image(array_to_image(sim.render("scene"), "rgb8", stamp=stamp), "png"))
            key = _ns(stamp)
            assert h.spin_until(lambda k=key: k in crops, 15.0), f"scene frame at {sim.t:.2f} s unanswered"
            base_from_world = tf.invert(sim.world_from_base())
            truth = [tf.apply(base_from_world, lf.leaf.position) for lf in sim.leaves]
            for c in crops[key].crops:
                p = np.array([c.position.x, c.position.y])
                errors.append(min(np.linalg.norm(p - q[:2]) for q in truth))
        assert len(errors) >= 10, f"only {len(errors)} crop positions:\n{proc.output()}"
        print(f"scene, compressed + rectified: {len(errors)} crops, max error {max(errors) * 1e3:.1f} mm")
        assert max(errors) < 0.010, errors
        assert "images rectified" in proc.output()
    finally:
        h.close()
        proc.stop()
