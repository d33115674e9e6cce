"""`play` on bags our recorder did not write (the mcap library's Writer, rosbags' rosbag2 Writer): no Statistics
record, a std_msgs/msg/Empty topic, a topic whose type is not installed (no messages), one recorded with another
type hash; played with `play --clock BAG` as a user types it. Everything playable arrives, in order and on the
recorded schedule, /clock runs, the two unplayable topics are named in the output, and the player ends; and the
player API with a per-topic transform and a real-time priority.

Run: scripts/run.sh python -m pytest tests/integration/test_bag_play.py -q
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import rclpy
from mcap.writer import Writer
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty

from spray_bag.definitions import DefinitionCache
from spray_core.ros.conversions import stamp_to_ns
from spray_core.ros.process import child_env, stop_process

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
BASE = 1_700_000_000 * 10**9
N = 40
PERIOD_NS = 25_000_000  # 1 s of bag


def joint_state(i: int) -> bytes:
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="b"),
        name=["waist"],
        position=np.array([float(i)]),
        velocity=np.array([], dtype=float),
        effort=np.array([], dtype=float),
    )
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


EMPTY = bytes(TS.serialize_cdr(T["std_msgs/msg/Empty"](), "std_msgs/msg/Empty"))


def write_mcap_without_statistics(path) -> None:
    defs = DefinitionCache()
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2048, use_statistics=False)
        w.start(profile="ros2", library="test")

        def channel(topic, type_name, text, type_hash=""):
            sid = w.register_schema(name=type_name, encoding="ros2msg", data=text.encode())
            return w.register_channel(topic, "cdr", sid, {"offered_qos_profiles": "", "topic_type_hash": type_hash})

        js = channel("/joints", "sensor_msgs/msg/JointState", defs.full_text("sensor_msgs/msg/JointState"))
        em = channel("/tick", "std_msgs/msg/Empty", "", TS.hash_rihs01("std_msgs/msg/Empty"))
        channel("/gone", "nope_msgs/msg/Gone", "int32 x\n")
        changed = channel("/changed", "std_msgs/msg/Empty", "", "RIHS01_" + "cd" * 32)
        for i in range(N):
            t = BASE + i * PERIOD_NS
            w.add_message(js, log_time=t, data=joint_state(i), publish_time=t, sequence=i)
            w.add_message(em, log_time=t + 1000, data=EMPTY, publish_time=t, sequence=i)
            w.add_message(changed, log_time=t + 2000, data=EMPTY, publish_time=t, sequence=i)
        w.finish()


def play_and_listen(domain: int, bag, *play_args, timeout: float = 60.0):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("bag_play_sink", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got: dict[str, list] = {"/joints": [], "/tick": [], "/changed": [], "/clock": []}
    node.create_subscription(JointState, "/joints", lambda m: got["/joints"].append((time.monotonic(), m)), 100)
    node.create_subscription(Empty, "/tick", lambda m: got["/tick"].append(time.monotonic()), 100)
    node.create_subscription(Empty, "/changed", lambda m: got["/changed"].append(m), 100)
    node.create_subscription(Clock, "/clock", lambda m: got["/clock"].append(stamp_to_ns(m.clock)), 100)
    argv = [sys.executable, "-m", "spray_bag.cli", "play", *play_args, str(bag), "--wait-for-subscribers", "15"]
    proc = subprocess.Popen(argv, env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        finished = proc.poll() is not None
    finally:
        stop_process(proc)
        stdout, stderr = proc.communicate()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert finished, f"play did not end within {timeout} s: {stderr[-2000:]}"
    assert proc.returncode == 0, stderr[-2000:]
    return got, json.loads(stdout.strip().splitlines()[-1]), stderr


def test_play_clock_bag_without_statistics_with_empty_unknown_and_changed_types(ros_domain, tmp_path):
    bag = tmp_path / "nostats.mcap"
    write_mcap_without_statistics(bag)
    got, report, stderr = play_and_listen(ros_domain, bag, "--clock")
    assert [m.position[0] for _, m in got["/joints"]] == [float(i) for i in range(N)]
    assert len(got["/tick"]) == N and not got["/changed"]
    assert report["published"] == {"/joints": N, "/tick": N}
    ignored = " ".join(report["ignored"])
    assert "/gone" in ignored and "nope_msgs" in ignored and "/changed" in ignored and "type hash mismatch" in ignored
    assert "ignoring topic /gone" in stderr  # the node's warning on the console too
    span = got["/joints"][-1][0] - got["/joints"][0][0]
    assert 0.9 < span < 3.0  # 0.975 s of bag at rate 1 (loose: a shared machine)
    clock = got["/clock"]
    assert len(clock) >= 20 and clock == sorted(clock) and BASE <= clock[0] <= clock[-1] <= BASE + 2 * 10**9
    assert report["lateness"]["count"] == 2 * N


def test_play_a_rosbags_bag_with_an_empty_topic(ros_domain, tmp_path):
    with RosbagsWriter(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        e = w.add_connection("/tick", "std_msgs/msg/Empty", typestore=TS)
        j = w.add_connection("/joints", "sensor_msgs/msg/JointState", typestore=TS)
        for i in range(10):
            w.write(e, BASE + i * 10**7, EMPTY)
            w.write(j, BASE + i * 10**7 + 1, joint_state(i))
    got, report, _ = play_and_listen(ros_domain, tmp_path / "rb", "--rate", "2")
    assert report["published"] == {"/tick": 10, "/joints": 10} and "ignored" not in report
    assert len(got["/tick"]) == 10 and [m.position[0] for _, m in got["/joints"]] == [float(i) for i in range(10)]
    assert os.path.isfile(tmp_path / "rb" / "metadata.yaml")


def test_player_transform_hook_and_priority_in_process(ros_domain, tmp_path):
    """The per-topic transform runs ahead of the schedule and sets what is published; with a real-time priority
    the thread that called play() has its own policy back afterwards."""
    import threading

    from spray_bag.playback import TopicTransform
    from spray_bag.player import BagPlayer, PlayOptions

    bag = tmp_path / "nostats.mcap"
    write_mcap_without_statistics(bag)

    def doubled(data: bytes) -> bytes:
        msg = TS.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        msg.position = msg.position * 2
        return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))

    def transform(info):
        return TopicTransform("sensor_msgs/msg/JointState", doubled) if info.name == "/joints" else None

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = Node("bag_play_api", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got = []
    node.create_subscription(JointState, "/joints", lambda m: got.append(m.position[0]), 100)
    policies = {}
    try:
        player = BagPlayer(
            node, bag, PlayOptions(topics=["/joints"], rate=4.0, transform=transform, realtime_priority=5)
        )
        assert player.wait_for_subscribers(15.0)

        def run():
            policies["before"] = os.sched_getscheduler(0)
            player.play()
            policies["after"] = os.sched_getscheduler(0)

        t = threading.Thread(target=run)
        t.start()
        while t.is_alive():
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5
        while time.monotonic() < end and len(got) < N:
            executor.spin_once(timeout_sec=0.01)
        player.close()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert got == [2.0 * i for i in range(N)]
    assert player.lateness.summary()["count"] == N
    assert policies["after"] == policies["before"] == os.SCHED_OTHER
    assert player.priority_note.startswith("publishing at SCHED_FIFO") or "not permitted" in player.priority_note
