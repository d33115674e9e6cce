"""spray_bag reads every legal bag and plays it on schedule: bags written by `rosbags` (rosbag2 Writer, MCAP storage)
and by the `mcap` library directly, none by our writer: a std_msgs/msg/Empty topic (empty schema text), no
Statistics record, no message indexes, no chunks, messages written out of log-time order and across split files,
a topic whose type is not installed, a recorded type hash that is not the installed type's; the player's core
(read-ahead, schedule, transforms) without ROS; the CLI's `--clock BAG` and a closed output pipe.

Run: scripts/run.sh python -m pytest tests/unit/test_bag_read.py -q
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest
from mcap.writer import CompressionType, IndexType, Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from spray_bag import cli, playback
from spray_bag.definitions import DefinitionCache
from spray_bag.errors import BagError
from spray_bag.player import installed_hash
from spray_bag.reader import Bag, info_dict, info_text

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
BASE = 1_700_000_000 * 10**9
WRONG_HASH = "RIHS01_" + "ab" * 32


def cdr(msg, type_name):
    return bytes(TS.serialize_cdr(msg, type_name))


def joints(i):
    return cdr(
        T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="base_link"
            ),
            name=["waist"],
            position=__import__("numpy").array([0.1 * i]),
            velocity=__import__("numpy").array([], dtype=float),
            effort=__import__("numpy").array([], dtype=float),
        ),
        "sensor_msgs/msg/JointState",
    )


EMPTY = cdr(T["std_msgs/msg/Empty"](), "std_msgs/msg/Empty")
JOINT_STATE_DEF = DefinitionCache().full_text("sensor_msgs/msg/JointState")
CHECK = installed_hash(DefinitionCache())


def mcap_bag(path, messages, channels, chunk_size=1024, **writer_args):
    """An .mcap file written with the mcap library: `channels` {topic: (type, definition, metadata)}, `messages`
    [(topic, log time, data)] in the order given."""
    with open(path, "wb") as fh:
        w = Writer(
            fh, chunk_size=chunk_size, compression=writer_args.pop("compression", CompressionType.ZSTD), **writer_args
        )
        w.start(profile="ros2", library="test")
        ids = {}
        for topic, (type_name, definition, metadata) in channels.items():
            sid = w.register_schema(name=type_name, encoding="ros2msg", data=definition.encode())
            ids[topic] = w.register_channel(topic, "cdr", sid, metadata={"offered_qos_profiles": "", **metadata})
        for seq, (topic, t, data) in enumerate(messages):
            w.add_message(ids[topic], log_time=t, data=data, publish_time=t, sequence=seq)
        w.finish()
    return path


JOINT_CHANNEL = {"/joints": ("sensor_msgs/msg/JointState", JOINT_STATE_DEF, {})}


# -- what the old reader refused or misread ----------------------------------------------------------------------
def test_empty_message_topics_read_from_rosbags_and_mcap_bags(tmp_path):
    with RosbagsWriter(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        e = w.add_connection("/empty", "std_msgs/msg/Empty", typestore=TS)
        j = w.add_connection("/joints", "sensor_msgs/msg/JointState", typestore=TS)
        for i in range(3):
            w.write(e, BASE + i * 10**8, EMPTY)
            w.write(j, BASE + i * 10**8 + 1, joints(i))
    mcap_bag(
        tmp_path / "m.mcap",
        [("/empty", BASE + i, EMPTY) for i in range(4)],
        {"/empty": ("std_msgs/msg/Empty", "", {})},
    )
    with Bag(tmp_path / "rb") as bag:
        assert bag.definition("/empty") == ("ros2msg", "")
        assert {t.name: t.message_count for t in bag.topics.values()} == {"/empty": 3, "/joints": 3}
        assert [m.topic for m in bag.messages()] == ["/empty", "/joints"] * 3
    d = info_dict(tmp_path / "m.mcap")
    assert d["topics"][0]["type"] == "std_msgs/msg/Empty" and d["message_count"] == 4
    with Bag(tmp_path / "m.mcap") as bag:
        assert [m.data for m in bag.messages()] == [EMPTY] * 4


@pytest.mark.parametrize(
    "layout",
    [
        {"use_statistics": False},
        {"use_statistics": False, "index_types": IndexType.CHUNK},  # chunk indexes without message indexes
        {"use_statistics": False, "index_types": IndexType.NONE},  # no chunk index: a linear read
        {"use_statistics": False, "use_chunking": False},
    ],
    ids=["no-statistics", "no-message-index", "no-chunk-index", "no-chunks"],
)
def test_a_bag_without_statistics_has_its_real_times_and_counts(tmp_path, layout):
    msgs = [("/joints", BASE + 5 * 10**8 + i * 10**7, joints(i)) for i in range(60)]
    path = mcap_bag(tmp_path / "n.mcap", msgs, JOINT_CHANNEL, **layout)
    d = info_dict(path)
    assert (d["start_ns"], d["end_ns"]) == (msgs[0][1], msgs[-1][1])
    assert d["duration_ns"] == 59 * 10**7 and d["message_count"] == 60 and d["topics"][0]["count"] == 60
    assert "Nov 14 2023" in info_text(path) and "Duration:          0.590000000s" in info_text(path)
    with Bag(path) as bag:
        assert bag.time_range() == (msgs[0][1], msgs[-1][1])
        got = list(bag.messages(start_ns=msgs[30][1]))
        assert [m.log_time_ns for m in got] == [t for _, t, _ in msgs[30:]]


def test_messages_written_out_of_order_come_in_log_time_order_across_files(tmp_path):
    """The recorder wrote late messages into later chunks, and split files overlap in time: rosbag2's reader
    order (log time) must hold across chunks and files."""
    (tmp_path / "b").mkdir()
    times = [BASE + ((i * 37) % 100) * 10**6 for i in range(100)]  # a permutation of 100 instants
    mcap_bag(
        tmp_path / "b" / "b_0.mcap",
        [("/joints", t, joints(k)) for k, t in enumerate(times[:50])],
        JOINT_CHANNEL,
        chunk_size=512,
    )
    mcap_bag(
        tmp_path / "b" / "b_1.mcap",
        [("/joints", t, joints(k)) for k, t in enumerate(times[50:], 50)],
        JOINT_CHANNEL,
        chunk_size=512,
        compression=CompressionType.LZ4,
    )
    with Bag(tmp_path / "b") as bag:
        got = list(bag.messages())
        assert [m.log_time_ns for m in got] == sorted(times)
        assert bag.time_range() == (min(times), max(times))
        assert [m.log_time_ns for m in bag.messages(end_ns=BASE + 10 * 10**6)] == sorted(times)[:10]


def test_reading_is_a_merge_with_bounded_memory(tmp_path, monkeypatch):
    """A bag written in order: the first message comes after its chunk alone was read, and while reading no more
    than two chunks' messages are held (the next chunk opens when its first instant is due)."""
    from spray_bag import reader

    msgs = [("/joints", BASE + i * 10**6, joints(i)) for i in range(400)]
    path = mcap_bag(tmp_path / "o.mcap", msgs, JOINT_CHANNEL, chunk_size=2048)
    reads = []
    real = reader.McapFile.read_chunk
    monkeypatch.setattr(reader.McapFile, "read_chunk", lambda self, *a: reads.append(1) or real(self, *a))
    with Bag(path) as bag:
        assert len(bag.files[0].summary.chunk_indexes) >= 10
        per_chunk = 400 / len(bag.files[0].summary.chunk_indexes)
        it = bag.messages()
        next(it)
        assert len(reads) == 1
        for k, _ in enumerate(it, start=2):
            assert (len(reads) - 1) * per_chunk <= k + per_chunk  # never more than one chunk ahead
        assert len(reads) == len(bag.files[0].summary.chunk_indexes)


# -- which topics play -------------------------------------------------------------------------------------------
def test_installed_type_hashes_are_rosbags_rihs01():
    cache = DefinitionCache()
    for name in (
        "std_msgs/msg/Empty",
        "sensor_msgs/msg/Image",
        "geometry_msgs/msg/TwistStamped",
        "diagnostic_msgs/msg/DiagnosticArray",
        "rosgraph_msgs/msg/Clock",
    ):
        assert cache.type_hash(name) == TS.hash_rihs01(name)


def test_unknown_type_without_messages_and_type_hash_mismatch_are_skipped(tmp_path):
    channels = {
        **JOINT_CHANNEL,
        "/gone": ("nope_msgs/msg/Gone", "int32 x\n", {}),  # not installed, no messages
        "/changed": ("std_msgs/msg/Empty", "", {"topic_type_hash": WRONG_HASH}),  # recorded from another Empty
        "/empty": ("std_msgs/msg/Empty", "", {"topic_type_hash": TS.hash_rihs01("std_msgs/msg/Empty")}),
    }
    msgs = [("/joints", BASE + i, joints(i)) for i in range(3)] + [("/changed", BASE + 9, EMPTY)]
    msgs.append(("/empty", BASE + 10, EMPTY))
    path = mcap_bag(tmp_path / "t.mcap", msgs, channels)
    with Bag(path) as bag:
        chosen, warnings = playback.select_topics(bag.topics, bag.recorded_hashes, None, CHECK)
        assert sorted(t.name for t in chosen) == ["/empty", "/joints"]
        assert len(warnings) == 2
        gone, changed = sorted(warnings)
        assert "/changed" in gone and "type hash mismatch" in gone and WRONG_HASH in gone
        assert "/gone" in changed and "nope_msgs" in changed
        # named explicitly, they are refused rather than skipped
        with pytest.raises(BagError, match="/gone.*nope_msgs"):
            playback.select_topics(bag.topics, bag.recorded_hashes, ["/joints", "/gone"], CHECK)
        with pytest.raises(BagError, match="/changed: type hash mismatch"):
            playback.select_topics(bag.topics, bag.recorded_hashes, ["/changed"], CHECK)
        with pytest.raises(BagError, match="topics not in the bag: /nothing"):
            playback.select_topics(bag.topics, bag.recorded_hashes, ["/nothing"], CHECK)


def test_a_type_hash_in_metadata_yaml_is_checked(tmp_path):
    """rosbags writes the hash into metadata.yaml only, not into the channel; here one from a changed definition."""
    with RosbagsWriter(tmp_path / "h", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/j", "sensor_msgs/msg/JointState", typestore=TS)
        ok = w.add_connection("/e", "std_msgs/msg/Empty", typestore=TS)
        w.write(c, BASE, joints(0))
        w.write(ok, BASE + 1, EMPTY)
    meta_path = tmp_path / "h" / "metadata.yaml"
    good = TS.hash_rihs01("sensor_msgs/msg/JointState")
    assert good in meta_path.read_text()
    meta_path.write_text(meta_path.read_text().replace(good, WRONG_HASH))
    with Bag(tmp_path / "h") as bag:
        assert bag.recorded_hashes["/j"] == {WRONG_HASH}
        chosen, warnings = playback.select_topics(bag.topics, bag.recorded_hashes, None, CHECK)
        assert [t.name for t in chosen] == ["/e"] and "type hash mismatch" in warnings[0]


def test_nothing_left_to_play_is_an_error(tmp_path):
    path = mcap_bag(
        tmp_path / "u.mcap",
        [("/x", BASE, b"\x00\x01\x00\x00\x05\x00\x00\x00")],
        {"/x": ("nope_msgs/msg/Nope", "int32 x\n", {})},
    )
    with Bag(path) as bag, pytest.raises(BagError, match="nothing to play.*nope_msgs"):
        playback.select_topics(bag.topics, bag.recorded_hashes, None, CHECK)


# -- the player's core -------------------------------------------------------------------------------------------
def test_schedule_publishes_everything_in_order_from_the_read_ahead_thread(tmp_path):
    msgs = [("/joints", BASE + i * 2 * 10**6, joints(i)) for i in range(100)]  # 0.2 s at 2 ms
    path = mcap_bag(tmp_path / "s.mcap", msgs, JOINT_CHANNEL, chunk_size=4096)
    threads = set()

    def convert(data):
        threads.add(threading.current_thread().name)
        return data + b"!"

    got, clocks = [], []
    with Bag(path) as bag:
        source = playback.ReadAhead(bag.messages(), transforms={"/joints": playback.TopicTransform("x/msg/Y", convert)})
        lat = playback.run_schedule(
            source,
            lambda m: got.append((time.monotonic(), m)),
            BASE,
            2.0,
            threading.Event(),
            clock=clocks.append,
            clock_hz=100.0,
        )
        source.close()
    assert [m.log_time_ns for _, m in got] == [t for _, t, _ in msgs]
    assert all(m.data.endswith(b"!") and m.type == "x/msg/Y" for _, m in got)
    assert threads == {"bag_read_ahead"}
    # rate 2: 0.198 s of bag in 0.099 s; each message at or after its instant
    span = got[-1][0] - got[0][0]
    assert span >= 0.099 * 0.999
    s = lat.summary()
    assert s["count"] == 100 and s["median_ms"] >= 0.0
    assert len(clocks) >= 5 and clocks == sorted(clocks) and BASE <= clocks[0] and clocks[-1] <= BASE + 3 * 10**8


def test_read_ahead_is_bounded_and_passes_errors_on():
    produced = []

    def messages():
        for i in range(50):
            produced.append(i)
            yield playback.BagMessage("/a", "t/msg/T", bytes(1000), i, i)

    source = playback.ReadAhead(messages(), max_bytes=10_000)
    source.primed(2.0)
    assert 10 <= len(produced) <= 12  # full: 10 kB queued, the producer waits (one more taken from the bag)
    assert [source.get().log_time_ns for _ in range(50)] == list(range(50))
    assert source.get() is None and source.finished
    source.close()

    def broken():
        yield playback.BagMessage("/a", "t/msg/T", b"x", 0, 0)
        raise BagError("corrupt chunk at byte 123")

    source = playback.ReadAhead(broken())
    assert source.get().data == b"x"
    with pytest.raises(BagError, match="corrupt chunk"):
        source.get()
    source.close()


def test_stop_ends_the_schedule_at_once(tmp_path):
    msgs = [("/joints", BASE + i * 10**9, joints(i)) for i in range(5)]  # 4 s of bag
    path = mcap_bag(tmp_path / "w.mcap", msgs, JOINT_CHANNEL)
    stop, got = threading.Event(), []
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    with Bag(path) as bag:
        source = playback.ReadAhead(bag.messages())
        playback.run_schedule(source, got.append, BASE, 1.0, stop)
        source.close()
    assert len(got) == 1 and time.monotonic() - t0 < 2.0


def test_lateness_summary_figures():
    lat = playback.Lateness()
    for ms in range(1, 101):  # 1..100 ms
        lat.add(ms / 1e3)
    s = lat.summary()
    assert s["count"] == 100 and s["max_ms"] == pytest.approx(100.0)
    assert s["median_ms"] == pytest.approx(50.5) and s["p99_ms"] == pytest.approx(99.01)
    assert s["over_5ms"] == 95


# -- the CLI -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "bag", "hz"),
    [
        (["play", "--clock", "BAG"], "BAG", 100.0),
        (["play", "--clock", "BAG", "--topics", "/a"], "BAG", 100.0),
        (["play", "--clock", "50", "BAG"], "BAG", 50.0),
        (["play", "BAG", "--clock"], "BAG", 100.0),
        (["play", "BAG", "--clock", "20"], "BAG", 20.0),
        (["play", "BAG"], "BAG", 0.0),
    ],
)
def test_play_clock_takes_an_optional_rate(argv, bag, hz):
    parser = cli._parser()
    args = parser.parse_args(argv)
    cli._fix_clock_argument(parser, args)
    assert (args.bag, args.clock) == (bag, hz)


def test_play_clock_with_a_number_that_is_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "30").mkdir()
    parser = cli._parser()
    args = parser.parse_args(["play", "--clock", "30"])
    cli._fix_clock_argument(parser, args)
    assert (args.bag, args.clock) == ("30", 100.0)
    for bad in (["play", "--clock", "fast", "BAG"], ["play", "--clock"], ["play", "--clock", "-3", "BAG"]):
        with pytest.raises(SystemExit):
            args = parser.parse_args(bad)
            cli._fix_clock_argument(parser, args)


def test_info_into_a_closed_pipe_ends_quietly(tmp_path):
    path = mcap_bag(tmp_path / "p.mcap", [("/joints", BASE + i, joints(i)) for i in range(3)], JOINT_CHANNEL)
    read_end, write_end = os.pipe()
    os.close(read_end)  # as `info | head` once head has exited
    try:
        r = subprocess.run(
            [sys.executable, "-m", "spray_bag.cli", "info", str(path)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    finally:
        os.close(write_end)
    assert r.returncode == cli.EXIT_BROKEN_PIPE and "Traceback" not in r.stderr and "Error" not in r.stderr
    ok = subprocess.run(
        [sys.executable, "-m", "spray_bag.cli", "info", "--json", str(path)], capture_output=True, text=True, timeout=60
    )
    assert ok.returncode == 0 and json.loads(ok.stdout)["message_count"] == 3


def test_read_ahead_thread_priority_is_its_own():
    """A thread inherits its creator's policy: the reader runs at the priority it is given (0: normal), whatever
    the publishing thread that created it runs at."""
    seen = {}

    def messages(key):
        seen[key] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        yield playback.BagMessage("/a", "t/msg/T", b"x", 0, 0)

    def publisher_thread():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        except PermissionError:
            seen["refused"] = True
            return
        for key, priority in (("normal", 0), ("fifo", 3)):
            source = playback.ReadAhead(messages(key), realtime_priority=priority)
            assert source.get().data == b"x"
            source.close()

    t = threading.Thread(target=publisher_thread)
    t.start()
    t.join()
    if seen.get("refused"):
        pytest.skip("SCHED_FIFO not permitted here")
    assert seen == {"normal": (os.SCHED_OTHER, 0), "fifo": (os.SCHED_FIFO, 3)}
