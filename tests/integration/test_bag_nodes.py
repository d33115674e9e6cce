"""spray_bag recorder and player as processes: what the recorder writes equals what was published (read back by
rosbags and mcap-ros2-support), kill -9 leaves a file that `recover` reads, the player replays with timing,
remapping, topic selection, start offset and /clock, and the CLI fails fast and clearly on bad bags.

Run: scripts/run.sh python -m pytest tests/integration/test_bag_nodes.py -q
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import TwistStamped
from mcap_ros2.reader import read_ros2_messages
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image, JointState

from spray_bag.player import BagPlayer, PlayOptions
from spray_bag.writer import BagWriter
from spray_core.ros import qos
from spray_core.ros.conversions import stamp_to_ns
from spray_core.ros.process import child_env, stop_process
from spray_interfaces.msg import MomentFeatures

TS = get_typestore(Stores.ROS2_JAZZY)
BAG_CLI = [sys.executable, "-m", "spray_bag.cli"]


def make_context(domain_id):
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    return ctx


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def wait_matched(executor, pubs, timeout=15.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(p.get_subscription_count() > 0 for p in pubs):
            return True
        executor.spin_once(timeout_sec=0.05)
    return False


def stamp(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
    return msg


def make_image(i, w=640, h=480):
    img = Image(height=h, width=w, encoding="rgb8", step=w * 3)
    img.header.frame_id = "hand_camera_optical"
    img.data = ((np.arange(w * h * 3, dtype=np.uint32) * 7 + i) % 256).astype(np.uint8).tobytes()
    return stamp(img, 10**9 * 100 + i * 33_333_333)


def make_joints(i):
    js = JointState(
        name=["waist", "shoulder", "elbow", "wrist"],
        position=[0.01 * i, -0.5, 1.0, 0.1 * (i % 7)],
        velocity=[0.0, 0.1, -0.1, float(i)],
    )
    return stamp(js, 10**9 * 100 + i * 10_000_000)


def make_twist(i):
    tw = TwistStamped()
    tw.header.frame_id = "hand_camera_optical"
    tw.twist.linear.x, tw.twist.angular.z = 0.001 * i, -0.02 * i
    return stamp(tw, 10**9 * 100 + i * 33_333_333)


def make_features(i):
    f = MomentFeatures(
        status=0, xg=320.0 + i, yg=240.0 - i, size=50.0, area=2000.0 + i, image_width=640, image_height=480, blob_id=i
    )
    return stamp(f, 10**9 * 100 + i * 33_333_333)


def start_recorder(tmp_path, domain_id, topics, *extra):
    out = tmp_path / "rec"
    proc = subprocess.Popen(
        [*BAG_CLI, "record", "-o", str(out), "--topics", *topics, *extra],
        env=child_env(domain_id),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, out


def test_recorded_messages_equal_published(ros_domain, tmp_path):
    ctx = make_context(ros_domain)
    node = Node("bag_test_publisher", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    streams = {
        "/hand_camera/image_raw": (Image, qos.SENSOR_QOS, make_image, 15),
        "/joint_states": (JointState, qos.SENSOR_QOS, make_joints, 120),
        "/servo/twist_cmd": (TwistStamped, qos.COMMAND_QOS, make_twist, 15),
    }
    streams["/perception/features"] = (MomentFeatures, qos.COMMAND_QOS, make_features, 15)  # a type of ours
    pubs = {t: node.create_publisher(c, t, p) for t, (c, p, _, _) in streams.items()}
    proc, out = start_recorder(tmp_path, ros_domain, list(streams))
    sent = {t: [] for t in streams}
    try:
        assert wait_matched(ex, pubs.values()), "recorder did not subscribe to every topic"
        t_start = time.time_ns()
        for k in range(120):  # joint states at ~100 Hz, the others every 8th tick
            for topic, (_, _, make, n) in streams.items():
                i = len(sent[topic])
                if i < n and (topic == "/joint_states" or k % 8 == 0):
                    msg = make(i)
                    pubs[topic].publish(msg)
                    sent[topic].append(msg)
            spin_for(ex, 0.01)
        t_end = time.time_ns()
        spin_for(ex, 1.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
        stdout, stderr = proc.communicate()
    finally:
        stop_process(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, stderr[-2000:]
    assert (out / "metadata.yaml").is_file() and (out / "rec_0.mcap").is_file()
    # rosbags: the whole directory
    got = {}
    with AnyReader([out], default_typestore=TS) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/joint_states"].ext.offered_qos_profiles[0].reliability.name.lower() == "reliable"
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in sent.items()}
    for (_, a), b in zip(got["/joint_states"], sent["/joint_states"], strict=True):
        assert list(a.position) == list(b.position) and list(a.name) == list(b.name)
        assert (a.header.stamp.sec, a.header.stamp.nanosec) == (b.header.stamp.sec, b.header.stamp.nanosec)
    for (_, a), b in zip(got["/hand_camera/image_raw"], sent["/hand_camera/image_raw"], strict=True):
        assert a.width == 640 and a.encoding == "rgb8" and a.data.tobytes() == bytes(b.data)
    assert got["/servo/twist_cmd"][7][1].twist.angular.z == pytest.approx(-0.14)
    for (_, a), b in zip(got["/perception/features"], sent["/perception/features"], strict=True):
        assert a.xg == b.xg and a.blob_id == b.blob_id and a.area == b.area
    # mcap-ros2-support: decode with the schema text in the file; log time = receive, publish = source time
    decoded = list(read_ros2_messages(str(out / "rec_0.mcap")))
    assert len(decoded) == sum(len(v) for v in sent.values())
    for m in decoded:
        assert t_start <= m.publish_time_ns <= m.log_time_ns <= t_end + 2 * 10**9
    js = [m.ros_msg for m in decoded if m.channel.topic == "/joint_states"]
    assert [list(m.velocity) for m in js] == [list(b.velocity) for b in sent["/joint_states"]]


def test_kill_9_leaves_a_recoverable_bag(ros_domain, tmp_path):
    ctx = make_context(ros_domain)
    node = Node("bag_test_kill", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub_j = node.create_publisher(JointState, "/joint_states", qos.SENSOR_QOS)
    pub_i = node.create_publisher(Image, "/hand_camera/image_raw", qos.SENSOR_QOS)
    proc, out = start_recorder(
        tmp_path, ros_domain, ["/joint_states", "/hand_camera/image_raw"], "--chunk-size", "200000"
    )
    n = 0
    try:
        assert wait_matched(ex, [pub_j, pub_i])
        for n in range(150):
            pub_j.publish(make_joints(n))
            if n % 10 == 0:
                pub_i.publish(make_image(n))
            spin_for(ex, 0.01)
        spin_for(ex, 0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
    finally:
        stop_process(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()
    t0 = time.monotonic()
    info = subprocess.run([*BAG_CLI, "info", str(out)], capture_output=True, text=True, timeout=20)
    assert info.returncode == 2 and "recover" in info.stderr and "not closed" in info.stderr
    rec = subprocess.run(
        [*BAG_CLI, "recover", str(out), "-o", str(tmp_path / "fixed")], capture_output=True, text=True, timeout=30
    )
    assert time.monotonic() - t0 < 20
    assert rec.returncode == 0, rec.stderr
    assert "NOT closed properly" in rec.stdout and "messages recovered:" in rec.stdout
    with AnyReader([tmp_path / "fixed"], default_typestore=TS) as reader:
        joints = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/joint_states"]
    assert 0 < len(joints) <= n + 1  # what was written up to the last complete chunk, in order, intact
    assert [j.velocity[3] for j in joints] == [float(i) for i in range(len(joints))]
    total = int(rec.stdout.split("total messages recovered:")[1].split()[0])
    assert total >= len(joints)


def write_play_bag(path, n_joints=100, n_images=10):
    """1 s of joint states at 100 Hz and images at 10 Hz, CDR from rosbags' serializer."""
    T = TS.types
    start = 1_700_000_000 * 10**9
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState", [], TS.hash_rihs01("sensor_msgs/msg/JointState"))
        w.add_topic("/cam", "sensor_msgs/msg/Image", [], TS.hash_rihs01("sensor_msgs/msg/Image"))
        events = [(start + i * 10**7, "j", i) for i in range(n_joints)] + [
            (start + i * 10**8 + 5, "c", i) for i in range(n_images)
        ]
        for t, kind, i in sorted(events):
            hdr = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="x"
            )
            if kind == "j":
                msg = T["sensor_msgs/msg/JointState"](
                    header=hdr, name=["a"], position=np.array([float(i)]), velocity=np.array([]), effort=np.array([])
                )
                w.write("/joint_states", bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState")), t, t)
            else:
                msg = T["sensor_msgs/msg/Image"](
                    header=hdr,
                    height=4,
                    width=4,
                    encoding="mono8",
                    is_bigendian=0,
                    step=4,
                    data=np.full(16, i, np.uint8),
                )
                w.write("/cam", bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Image")), t, t)
    return start


def test_play_cli_with_remap_rate_and_clock(ros_domain, tmp_path):
    start = write_play_bag(tmp_path / "p")
    ctx = make_context(ros_domain)
    node = Node("bag_test_sink", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got = {"j": [], "c": [], "clock": []}
    node.create_subscription(JointState, "/replayed", lambda m: got["j"].append((time.monotonic(), m)), 200)
    node.create_subscription(Image, "/cam", lambda m: got["c"].append(m), 50)
    node.create_subscription(Clock, "/clock", lambda m: got["clock"].append(stamp_to_ns(m.clock)), 100)
    proc = subprocess.Popen(
        [
            *BAG_CLI,
            "play",
            str(tmp_path / "p"),
            "--remap",
            "/joint_states:=/replayed",
            "--rate",
            "2",
            "--clock",
            "50",
            "--wait-for-subscribers",
            "10",
        ],
        env=child_env(ros_domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 25
        while proc.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        spin_for(ex, 0.5)
        stdout, stderr = proc.communicate(timeout=5)
    finally:
        stop_process(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, stderr[-2000:]
    assert [m.position[0] for _, m in got["j"]] == [float(i) for i in range(100)]
    assert [m.data[0] for m in got["c"]] == list(range(10))
    span = got["j"][-1][0] - got["j"][0][0]
    assert 0.3 < span < 1.5  # 0.99 s of bag at rate 2 ~ 0.5 s (loose: shared machine)
    clock = got["clock"]
    assert len(clock) >= 10 and clock == sorted(clock) and start <= clock[0] and clock[-1] <= start + 1.1e9


def test_player_api_start_offset_topic_selection_and_loop(ros_domain, tmp_path):
    start = write_play_bag(tmp_path / "p", n_joints=50, n_images=5)
    ctx = make_context(ros_domain)
    node = Node("bag_test_api", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got, cams = [], []
    node.create_subscription(JointState, "/joint_states", lambda m: got.append(stamp_to_ns(m.header.stamp)), 200)
    node.create_subscription(Image, "/cam", lambda m: cams.append(m), 50)
    try:
        player = BagPlayer(node, tmp_path / "p", PlayOptions(topics=["/joint_states"], start_offset_s=0.25, rate=4.0))
        assert list(player.publishers) == ["/joint_states"]
        assert player.wait_for_subscribers(10.0)
        player.start()
        while not player.done:
            ex.spin_once(timeout_sec=0.01)
        spin_for(ex, 0.3)
        assert player.error is None and player.published["/joint_states"] == 25
        assert got == [start + i * 10**7 for i in range(25, 50)] and not cams
        player.close()
        loop = BagPlayer(node, tmp_path / "p", PlayOptions(topics=["/cam"], rate=10.0, loop=True))
        assert loop.wait_for_subscribers(10.0)
        loop.start()
        end = time.monotonic() + 10
        while len(cams) < 12 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        loop.close()
        assert len(cams) >= 12 and [m.data[0] for m in cams[:7]] == [0, 1, 2, 3, 4, 0, 1]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_cli_fails_fast_and_clearly_on_bad_bags(tmp_path, ros_domain):
    write_play_bag(tmp_path / "good", n_joints=300, n_images=0)
    data = (tmp_path / "good" / "good_0.mcap").read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(data[: len(data) // 2])
    bad = bytearray(data)
    bad[len(data) // 3] ^= 0x55
    (tmp_path / "corrupt.mcap").write_bytes(bytes(bad))
    with BagWriter(tmp_path / "unknown") as w:
        w.add_topic("/x", "nope_msgs/msg/Nope", [], "", definition="int32 x\n")
        w.write("/x", b"\x00\x01\x00\x00\x05\x00\x00\x00", 10, 10)
    cases = [
        ("info", "trunc.mcap", "truncated or not closed"),
        ("play", "trunc.mcap", "truncated or not closed"),
        ("play", "corrupt.mcap", "corrupt chunk"),
        ("play", "unknown", "unknown message type 'nope_msgs"),
        ("info", "missing_dir", "no such bag"),
        ("recover", "nothing", "no such bag"),
    ]
    env = child_env(ros_domain)
    for command, name, words in cases:
        t0 = time.monotonic()
        r = subprocess.run(
            [*BAG_CLI, command, str(tmp_path / name)], capture_output=True, text=True, timeout=30, env=env
        )
        assert r.returncode != 0, (command, name, r.stdout)
        assert words in r.stderr, (command, name, r.stderr[-500:])
        assert time.monotonic() - t0 < 15


def test_full_rate_stream_loses_nothing_and_sigterm_closes_the_bag(ros_domain):
    """Both cameras (640x480 and 1296x966 rgb8), joint states at 200 Hz and small topics for 3 s, from another
    process, through scripts/bench_recorder.py; the recorder is stopped with SIGTERM and must have written (and
    closed, or the bag would not open) every published message."""
    script = Path(__file__).resolve().parents[2] / "scripts" / "bench_recorder.py"
    r = subprocess.run(
        [
            sys.executable,
            str(script),
            "--seconds",
            "3",
            "--compressions",
            "zstd",
            "--domain",
            str(ros_domain),
            "--stop-signal",
            "TERM",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=90,
        env=child_env(ros_domain),
    )
    assert r.returncode == 0, r.stderr[-2000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["published"] > 500 and result["lost"] == {}
    assert result["in_file"] == result["published"] == result["written"]


def test_record_all_discovers_late_topics_excludes_and_splits(ros_domain, tmp_path):
    ctx = make_context(ros_domain)
    node = Node("bag_test_all", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    out = tmp_path / "all"
    proc = subprocess.Popen(
        [
            *BAG_CLI,
            "record",
            "-a",
            "-o",
            str(out),
            "--exclude",
            "^/(rosout|parameter_events|skip)",
            "--compression",
            "lz4",
            "--max-bag-size",
            "5000",
            "--chunk-size",
            "1000",
        ],
        env=child_env(ros_domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        spin_for(ex, 1.0)  # the recorder is up before these topics exist
        pub_i = node.create_publisher(Image, "/late/image", qos.SENSOR_QOS)
        pub_s = node.create_publisher(JointState, "/skip_me", qos.SENSOR_QOS)
        pub_l = node.create_publisher(JointState, "/latched", qos.LATCHED_QOS)
        assert wait_matched(ex, [pub_i, pub_l])
        for i in range(12):
            pub_i.publish(make_image(i))
            pub_s.publish(make_joints(i))
            spin_for(ex, 0.03)
        pub_l.publish(make_joints(99))
        spin_for(ex, 0.8)
        assert pub_s.get_subscription_count() == 0
    finally:
        stop_process(proc)  # SIGTERM
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    info = json.loads(
        subprocess.run([*BAG_CLI, "info", "--json", str(out)], capture_output=True, text=True, timeout=20).stdout
    )
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert counts == {"/late/image": 12, "/latched": 1}
    assert len(info["files"]) >= 3 and info["files"][1] == "all_1.mcap" and info["compression"] == ["lz4"]
    latched = next(t for t in info["topics"] if t["name"] == "/latched")
    assert latched["qos"][0]["durability"] == "transient_local" and latched["type_hash"].startswith("RIHS01_")
    with AnyReader([out], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 13


def test_a_second_stop_drops_the_backlog_and_still_closes_a_valid_bag(ros_domain, tmp_path):
    """The launcher's SIGTERM after its SIGINT (abandon) while a long backlog waits for a slow disk: the recorder
    drops what is still queued and closes the bag at once; the bag is valid and holds what was written."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Bool

    from spray_bag.reader import Bag
    from spray_bag.recorder_node import RecorderNode, RecorderOptions

    ctx = make_context(ros_domain)
    # no executor spins here to prove that no earlier message can come: a zero reorder window writes in arrival
    # order (the queue is what is tested)
    node = RecorderNode(
        RecorderOptions(output=str(tmp_path / "rec"), topics=["/slow"], reorder_window_s=0.0), context=ctx
    )
    try:
        real_write = node.writer.write

        def slow_write(*a):  # a disk that takes 20 ms a message: 200 messages queue 4 s of work
            time.sleep(0.02)
            real_write(*a)

        node.writer.write = slow_write
        node.queue.put(("__topic__", "/slow", "std_msgs/msg/Bool", [], ""))
        data = serialize_message(Bool(data=True))
        for i in range(200):
            node.queue.put(("/slow", data, 10**9 + i, 10**9 + i))
        time.sleep(0.3)
        node.abandon()
        node.stop()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    written = node.written["/slow"]
    assert 0 < written < 200 and node.dropped == 200 - written, (written, node.dropped)  # the rest not written
    with Bag(tmp_path / "rec") as bag:
        assert sum(1 for _ in bag.messages(["/slow"])) == written


def test_a_crash_loses_at_most_about_a_second(ros_domain, tmp_path):
    """Issue 14.9: kill -9 of the recorder lost the last 7 s (a backlog held in memory). A known stream, camera-sized
    images at 10 Hz and joint states at 200 Hz, for 6 s; kill -9; `recover`: everything published up to 1.5 s
    before the kill is in the recovered bag. The chunk size is 64 MB here, so only the recorder's forced chunk
    closes (at least every 0.5 s) can have put the last seconds on disk; /diagnostics reports no drop."""
    from diagnostic_msgs.msg import DiagnosticArray

    ctx = make_context(ros_domain)
    node = Node("bag_test_crash", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub_j = node.create_publisher(JointState, "/joint_states", qos.SENSOR_QOS)
    pub_i = node.create_publisher(Image, "/hand_camera/image_raw", qos.SENSOR_QOS)
    diag = []
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diag.extend(s for s in m.status if "recorder" in s.name),
        qos.EVENT_QOS,
    )
    proc, out = start_recorder(
        tmp_path,
        ros_domain,
        ["/joint_states", "/hand_camera/image_raw", "/diagnostics"],
        "--chunk-size",
        str(64 * 1024 * 1024),
    )
    sent_j, sent_i = [], []  # (index, wall time published)
    try:
        assert wait_matched(ex, [pub_j, pub_i])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 6.0:
            k = len(sent_j)
            pub_j.publish(make_joints(k))
            sent_j.append((k, time.monotonic()))
            if k % 20 == 0:
                pub_i.publish(make_image(len(sent_i)))
                sent_i.append((len(sent_i), time.monotonic()))
            next_t = t0 + (k + 1) / 200.0
            while time.monotonic() < next_t:
                ex.spin_once(timeout_sec=max(0.0, next_t - time.monotonic()))
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
    finally:
        stop_process(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == -signal.SIGKILL
    rec = subprocess.run(
        [*BAG_CLI, "recover", str(out), "-o", str(tmp_path / "fixed")], capture_output=True, text=True, timeout=60
    )
    assert rec.returncode == 0, rec.stderr
    with AnyReader([tmp_path / "fixed"], default_typestore=TS) as reader:
        got_j = {
            int(reader.deserialize(raw, c.msgtype).velocity[3])
            for c, _, raw in reader.messages()
            if c.topic == "/joint_states"
        }
        got_i = {
            int(reader.deserialize(raw, c.msgtype).data[0])
            for c, _, raw in reader.messages()
            if c.topic == "/hand_camera/image_raw"
        }
    cutoff = t_kill - 1.5
    missing_j = [k for k, t in sent_j if t <= cutoff and k not in got_j]
    # make_image(i)'s first byte is i % 256: the images are told apart by it (fewer than 256 here)
    missing_i = [i for i, t in sent_i if t <= cutoff and i % 256 not in got_i]
    lost_s = t_kill - max((t for k, t in sent_j if k in got_j), default=t_kill - 6.0)
    print(
        f"kill -9: the recovered bag ends {lost_s:.2f} s before the kill ({len(got_j)} of {len(sent_j)} joint "
        f"states, {len(got_i)} of {len(sent_i)} images)"
    )
    assert not missing_j, (
        f"{len(missing_j)} joint states published >= 1.5 s before the kill are missing "
        f"(the bag ends {lost_s:.2f} s before it)"
    )
    assert not missing_i, f"images missing: {missing_i}"
    drops = [int(kv.value) for s in diag for kv in s.values if kv.key == "dropped_queue_full"]
    assert drops and max(drops) == 0, f"the recorder dropped messages: {drops}"  # a loss is not explained by drops


def test_a_slow_writer_keeps_the_queue_bounded_and_reports_the_drops(ros_domain, tmp_path):
    """Issue 14.9, the backlog: a writer slower than the stream (20 ms a message, 100 messages/s of 1 MB offered
    for 2 s) no longer queues without bound: every message written was handed to the writer within max_queue_s
    (0.5 s here) of its arrival, the queue's bytes stay within max_queue_bytes; what does not fit is dropped,
    counted per topic, reported on /diagnostics (WARN, with the count) and the bag holds the rest, in order."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray

    from spray_bag.reader import Bag
    from spray_bag.recorder_node import RecorderNode, RecorderOptions

    ctx = make_context(ros_domain)
    opts = RecorderOptions(  # reorder window 0: no executor here to release held messages (the queue is tested)
        output=str(tmp_path / "rec"), topics=["/big"], max_queue_s=0.5, max_queue_bytes=40 * 10**6, reorder_window_s=0.0
    )
    node = RecorderNode(opts, context=ctx)
    published = []
    node.diag._publisher.publish = published.append  # the /diagnostics arrays the node sends
    try:
        real_write = node.writer.write

        enqueued, waits = {}, []

        def slow_write(topic, data, recv, src):  # 20 ms a message: 50 messages/s at most
            waits.append(time.monotonic() - enqueued[recv])
            time.sleep(0.02)
            real_write(topic, data, recv, src)

        node.writer.write = slow_write
        node.queue.put(("__topic__", "/big", "std_msgs/msg/UInt8MultiArray", [], ""))
        ages, sizes, accepted = [], [], []
        t0 = time.monotonic()
        for i in range(200):
            data = serialize_message(UInt8MultiArray(data=bytes([i % 256]) * 1_000_000))
            enqueued[10**9 + i] = time.monotonic()
            if node.enqueue("/big", data, 10**9 + i, 10**9 + i):
                accepted.append(i)
            ages.append(node.queue.age())
            sizes.append(node.queue.bytes)
            time.sleep(max(0.0, t0 + (i + 1) * 0.01 - time.monotonic()))
        node.stop()  # drains: what waited too long is dropped there too
        node.report_status()
        n_status = len(published)
        node.report_status()  # nothing new: no status (the recorder records /diagnostics: an idle bag stays idle)
        assert len(published) == n_status
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert max(waits) <= 0.5 + 0.05, f"a message waited {max(waits):.2f} s for the writer"
    assert max(sizes) <= 40 * 10**6 and max(ages) <= 0.5 + 0.05
    written = node.written["/big"]
    assert node.overflow["/big"] == 200 - written > 0  # every message offered: written, or dropped and counted
    status = published[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == b"\x01" and "dropping messages" in status.message, status  # WARN
    assert int(values["dropped_queue_full"]) == node.overflow["/big"]
    with Bag(tmp_path / "rec") as bag:
        got = [m.data[-1] for m in bag.messages(["/big"])]  # the message's last byte: i % 256
    assert len(got) == written and got == sorted(got) and len(set(got)) == written  # in order, no duplicate


# ------------------------------------------------------------------------ log-time order and compressed images
HAND_FRAMES = 30


def render_hand_frames(n: int) -> list:
    """The eye-in-hand camera 0.30 m above a row of leaves, moving 3 mm a frame (a leaf in view throughout)."""
    from spray_core.scene import Leaf, leaf_outline
    from spray_perception import synthetic as syn

    rng = np.random.default_rng(7)
    cam = syn.hand_camera()
    leaves = [
        Leaf(leaf_outline(0.05, rng), np.array([x, 0.0, 0.0]), yaw=rng.uniform(0, 2 * np.pi)) for x in (0.0, 0.12, 0.24)
    ]
    return [
        syn.render_rgb(cam, syn.down_looking_pose(0.003 * k, 0.0, 0.30), leaves, rng, noise_sigma=4.0, blur_sigma=0.8)
        for k in range(n)
    ]


def check_log_time_order(mcap_path: Path) -> dict:
    """The MCAP in file order: log times never go back, chunks' time ranges do not overlap (from the summary's
    chunk indexes, as `mcap doctor` checks them). Returns the summary's channels by topic."""
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        summary = reader.get_summary()
    assert times and all(b >= a for a, b in zip(times, times[1:], strict=False)), "log times go back in the file"
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 3  # small chunks: the check has something to check
    for a, b in zip(chunks, chunks[1:], strict=False):
        assert b.message_start_time >= a.message_end_time, "chunk time ranges overlap"
    return {ch.topic: ch for ch in summary.channels.values()}


def test_recorder_writes_in_log_time_order_and_compresses_images(ros_domain, tmp_path):
    """A burst-heavy stream (joint states in bursts of 40 at once, images 640x480 at 10 Hz), recorded with
    `--image-format jpeg` and small chunks: the file is in log-time order (no overlapping chunks), the images are
    image_transport's <topic>/compressed (CompressedImage, "rgb8; jpeg compressed bgr8", its RIHS01 hash, read by
    rosbags) and decode close to what was published; then `spray_bag play --decompress-images` feeds a moment
    extractor process, whose features match the core's on the raw frames."""
    from sensor_msgs.msg import CameraInfo

    from spray_core.ros.compressed_image import decompress_image
    from spray_core.ros.conversions import array_to_image, camera_to_camera_info, image_to_array, ns_to_stamp
    from spray_eval.configuration import resolve
    from spray_perception import synthetic as syn

    frames = render_hand_frames(HAND_FRAMES)
    ctx = make_context(ros_domain)
    node = Node("bag_test_order", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub_i = node.create_publisher(Image, "/hand_camera/image_raw", qos.SENSOR_QOS)
    pub_c = node.create_publisher(CameraInfo, "/hand_camera/camera_info", qos.SENSOR_QOS)
    pub_j = node.create_publisher(JointState, "/joint_states", qos.SENSOR_QOS)
    topics_ = ["/hand_camera/image_raw", "/hand_camera/camera_info", "/joint_states"]
    proc, out = start_recorder(
        tmp_path, ros_domain, topics_, "--image-format", "jpeg", "--jpeg-quality", "90", "--chunk-size", "100000"
    )
    info = camera_to_camera_info(syn.hand_camera(), frame_id="hand_camera_optical")
    stamps = [10**9 * 100 + k * 100_000_000 for k in range(HAND_FRAMES)]
    try:
        assert wait_matched(ex, [pub_i, pub_c, pub_j]), "recorder did not subscribe"
        j = 0
        for k, rgb in enumerate(frames):
            pub_i.publish(array_to_image(rgb, "rgb8", stamp=stamps[k], frame_id="hand_camera_optical"))
            info.header.stamp = ns_to_stamp(stamps[k])
            pub_c.publish(info)
            for _ in range(40):  # a burst: the executor takes them after the image received later
                pub_j.publish(make_joints(j))
                j += 1
            spin_for(ex, 0.1)
        spin_for(ex, 1.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        stdout, stderr = proc.communicate()
    finally:
        stop_process(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, stderr[-2000:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["written"]["/hand_camera/image_raw/compressed"] == HAND_FRAMES
    assert summary["written"]["/joint_states"] == j and not summary["dropped_queue_full"]
    assert "in log-time order" in stderr  # the recorder's last word: nothing later than the window
    channels = check_log_time_order(out / "rec_0.mcap")
    assert "/hand_camera/image_raw" not in channels
    ch = channels["/hand_camera/image_raw/compressed"]
    assert ch.metadata["topic_type_hash"] == TS.hash_rihs01("sensor_msgs/msg/CompressedImage")
    with AnyReader([out], default_typestore=TS) as reader:
        conn = next(c for c in reader.connections if c.topic == "/hand_camera/image_raw/compressed")
        assert conn.msgtype == "sensor_msgs/msg/CompressedImage"
        packed = [reader.deserialize(raw, conn.msgtype) for _, _, raw in reader.messages(connections=[conn])]
    assert [stamp_to_ns(p.header.stamp) for p in packed] == stamps
    for p, rgb in zip(packed, frames, strict=True):
        assert p.format == "rgb8; jpeg compressed bgr8" and p.header.frame_id == "hand_camera_optical"
        msg = CompressedImage(format=p.format)
        msg.data = p.data.tobytes()
        back = image_to_array(decompress_image(msg))
        assert back.shape == rgb.shape and np.abs(back.astype(int) - rgb).mean() < 5.0  # the noise (sigma 4) dominates
        assert len(p.data) < rgb.nbytes / 5

    # replay: the compressed bag, decompressed by the player, into a moment extractor process
    exe = Path(__file__).resolve().parents[2] / "ros2_ws/install/spray_perception/lib/spray_perception/moment_extractor"
    params = Path(__file__).resolve().parents[2] / "src/spray_perception/config/perception.yaml"
    log = open(tmp_path / "moment_extractor.log", "w")
    extractor = subprocess.Popen(
        [str(exe), "--ros-args", "--params-file", str(params)],
        env=child_env(ros_domain),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    ctx = make_context(ros_domain)
    node = Node("bag_test_replay_sink", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    features = {}
    node.create_subscription(
        MomentFeatures, "/perception/features", lambda f: features.setdefault(stamp_to_ns(f.header.stamp), f), 100
    )
    player = None
    try:
        end = time.monotonic() + 20
        while not node.get_publishers_info_by_topic("/perception/features") and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        player = subprocess.Popen(
            [
                *BAG_CLI,
                "play",
                str(out),
                "--decompress-images",
                "--rate",
                "0.5",
                "--wait-for-subscribers",
                "15",
                "--topics",
                "/hand_camera/image_raw",
                "/hand_camera/camera_info",
            ],  # fmt: skip
            env=child_env(ros_domain),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        end = time.monotonic() + 40
        while player.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        spin_for(ex, 1.0)
        _, play_err = player.communicate(timeout=5)
    finally:
        if player is not None:
            stop_process(player)
        stop_process(extractor)
        log.close()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert player.returncode == 0, play_err[-2000:]
    # the core on the raw frames, configured as the shipped graph configures the node
    tracker = resolve().moment_extractor.tracker()
    ok = MomentFeatures.STATUS_OK
    compared = 0
    for stamp_ns, rgb in zip(stamps, frames, strict=True):
        raw = tracker.process(rgb)
        if stamp_ns not in features:  # the extractor reads the newest frame (depth 1): one may be skipped
            continue
        f = features[stamp_ns]
        assert f.status == raw.status
        if f.status == ok:
            compared += 1
            assert np.hypot(f.xg - raw.features.xg, f.yg - raw.features.yg) < 1.0
            assert abs(f.area - raw.features.area) / raw.features.area < 0.03
    assert len(features) >= HAND_FRAMES * 0.8, (len(features), (tmp_path / "moment_extractor.log").read_text()[-2000:])
    assert compared >= HAND_FRAMES * 0.8


def test_a_live_compressed_topic_is_not_recorded_twice(ros_domain, tmp_path):
    """A graph that already has image_transport's /cam/compressed beside /cam, recorded with --all and
    --image-format png: one /cam/compressed channel, the recorder's own (lossless, from /cam), the live one left
    out (a second channel of one name would be ambiguous to every reader); nothing recorded raw."""
    from spray_bag.reader import Bag
    from spray_bag.recorder_node import RecorderNode, RecorderOptions
    from spray_core.ros.compressed_image import compress_image, decompress_image
    from spray_core.ros.conversions import array_to_image, image_to_array

    ctx = make_context(ros_domain)
    pub_node = Node("bag_test_live_compressed", context=ctx)
    pub_raw = pub_node.create_publisher(Image, "/cam", qos.SENSOR_QOS)
    pub_live = pub_node.create_publisher(CompressedImage, "/cam/compressed", qos.SENSOR_QOS)
    rec = RecorderNode(
        RecorderOptions(output=str(tmp_path / "rec"), all_topics=True, image_format="png", poll_period_s=0.05),
        context=ctx,
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(pub_node)
    ex.add_node(rec)
    rgb = render_hand_frames(1)[0][:120, :160].copy()
    try:
        end = time.monotonic() + 15
        while not ("/cam" in rec.subscriptions_by_topic and "/cam/compressed" in rec._refused):
            assert time.monotonic() < end, (list(rec.subscriptions_by_topic), rec._refused)
            rec.spin_once(ex, 0.05)
        assert wait_matched(ex, [pub_raw])
        for i in range(5):
            img = array_to_image(rgb, "rgb8", stamp=10**9 + i)
            pub_raw.publish(img)
            pub_live.publish(compress_image(img, "jpeg", jpeg_quality=10))  # the live one: lossy, told apart
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                rec.spin_once(ex, 0.01)
        end = time.monotonic() + 5
        while rec.written["/cam/compressed"] < 5 and time.monotonic() < end:
            rec.spin_once(ex, 0.02)
        rec.stop()
    finally:
        rec.destroy_node()
        pub_node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert "/cam/compressed" not in rec.subscriptions_by_topic
    with Bag(tmp_path / "rec") as bag:
        assert "/cam" not in bag.topics and bag.topics["/cam/compressed"].type == "sensor_msgs/msg/CompressedImage"
        data = [m.data for m in bag.messages(["/cam/compressed"])]
    assert len(data) == 5
    from rclpy.serialization import deserialize_message

    for raw in data:
        msg = deserialize_message(bytes(raw), CompressedImage)
        assert msg.format == "rgb8; png compressed bgr8"
        np.testing.assert_array_equal(image_to_array(decompress_image(msg)), rgb)  # PNG: the very pixels
