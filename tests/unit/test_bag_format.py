"""spray_bag file-format core: definitions, QoS YAML, metadata.yaml, writer/reader round trips checked by the
independent readers `rosbags` (AnyReader) and `mcap-ros2-support`, splitting, and clean errors on truncated,
corrupt and schema-less files; recovery of an unfinished file.

Run: scripts/run.sh python -m pytest tests/unit/test_bag_format.py -q
CDR bytes come from rosbags' serializer (rclpy.serialization.serialize_message pads its output with extra bytes
that strict readers refuse; the recorder records the wire bytes, see tests/integration/test_bag_nodes.py).
"""

import numpy as np
import pytest
import yaml
from mcap.writer import Writer
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, JointState

from spray_bag import metadata as bag_metadata
from spray_bag import qos_yaml
from spray_bag.definitions import SEPARATOR, DefinitionCache, parse_dependencies, split_full_text
from spray_bag.errors import CorruptBagError, MissingSchemaError, TruncatedBagError, UnknownTypeError
from spray_bag.reader import Bag, info_dict, info_text, recover
from spray_bag.ros_qos import import_message_class
from spray_bag.writer import BagWriter

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
HASHES = {  # RIHS01 hashes of the Jazzy types: rosbags checks the channel's topic_type_hash against its own
    name: TS.hash_rihs01(name)
    for name in ("sensor_msgs/msg/Image", "sensor_msgs/msg/JointState", "geometry_msgs/msg/TwistStamped")
}
SENSOR_OFFER = qos_yaml.make_profile(
    history="unknown",
    depth=0,
    reliability="reliable",
    durability="volatile",
    deadline_ns=qos_yaml.INFINITE_NS,
    lifespan_ns=qos_yaml.INFINITE_NS,
    liveliness="automatic",
    liveliness_lease_duration_ns=qos_yaml.INFINITE_NS,
)


def header(ns, frame="f"):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
    )


def image(i, w=64, h=48):
    data = ((np.arange(w * h * 3) + i) % 251).astype(np.uint8)
    return T["sensor_msgs/msg/Image"](
        header=header(10**18 + i, "cam"), height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=data
    )


def joints(i):
    return T["sensor_msgs/msg/JointState"](
        header=header(10**18 + i),
        name=["waist", "elbow"],
        position=np.array([0.1 * i, -0.2]),
        velocity=np.array([1.0, 2.0 * i]),
        effort=np.array([], dtype=np.float64),
    )


def twist(i):
    v3 = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/TwistStamped"](
        header=header(10**18 + i, "hand_camera_optical"),
        twist=T["geometry_msgs/msg/Twist"](linear=v3(x=0.01 * i, y=0.0, z=-1.0), angular=v3(x=0.0, y=0.5, z=0.0)),
    )


def cdr(msg, type_name):
    return bytes(TS.serialize_cdr(msg, type_name))


MAKERS = {
    "/cam": (image, "sensor_msgs/msg/Image"),
    "/joints": (joints, "sensor_msgs/msg/JointState"),
    "/twist": (twist, "geometry_msgs/msg/TwistStamped"),
}


def write_bag(path, n=20, compression="zstd", **kwargs):
    sent = {}
    with BagWriter(path, compression=compression, **kwargs) as w:
        for topic, (_, type_name) in MAKERS.items():
            w.add_topic(topic, type_name, [SENSOR_OFFER], HASHES[type_name])
        for i in range(n):
            for k, (topic, (make, type_name)) in enumerate(MAKERS.items()):
                t = 2 * 10**18 + i * 10**7 + k
                sent.setdefault(topic, []).append((make(i), t))
                w.write(topic, cdr(make(i), type_name), log_time_ns=t, publish_time_ns=t - 1000)
    return sent


# -- definitions ------------------------------------------------------------------------------------------------
def test_full_definition_has_dependencies_in_rosbag2_layout():
    cache = DefinitionCache()
    text = cache.full_text("sensor_msgs/msg/Image")
    parts = split_full_text(text)
    assert parts[""] == cache.msg_file("sensor_msgs/msg/Image").read_text()
    assert list(parts)[1:] == ["std_msgs/Header", "builtin_interfaces/Time"]  # depth first, each once
    assert f"\n{SEPARATOR}\nMSG: std_msgs/Header\n" in text and len(SEPARATOR) == 80
    # TwistStamped: sorted dependencies, each only once although Vector3 is used twice
    parts = split_full_text(cache.full_text("geometry_msgs/msg/TwistStamped"))
    assert list(parts)[1:] == [
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3",
        "std_msgs/Header",
        "builtin_interfaces/Time",
    ]
    assert parse_dependencies("uint8 X=1\nstring<=5 s\nHeader h\nfoo/Bar[] b # c\n", "pkg") == ["foo/Bar", "pkg/Header"]


def test_spray_interfaces_definition_found_through_ament_prefix_path():
    try:
        text = DefinitionCache().full_text("spray_interfaces/msg/MomentFeatures")
    except UnknownTypeError:
        pytest.fail("spray_interfaces not built (make setup)")
    assert "MSG: std_msgs/Header" in text and "float64 xg" in text


def test_unknown_type_is_a_clear_error():
    with pytest.raises(UnknownTypeError, match="nope_msgs/msg/Nope"):
        DefinitionCache().full_text("nope_msgs/msg/Nope")
    with pytest.raises(UnknownTypeError, match="not of the form"):
        DefinitionCache().full_text("bad type")
    with pytest.raises(UnknownTypeError, match="nope_msgs.msg"):
        import_message_class("nope_msgs/msg/Nope")
    assert import_message_class("sensor_msgs/msg/Image") is Image


# -- QoS --------------------------------------------------------------------------------------------------------
def test_qos_yaml_round_trip_and_old_integer_form():
    text = qos_yaml.dump_profiles([SENSOR_OFFER])
    doc = yaml.safe_load(text)
    assert doc[0]["reliability"] == "reliable" and doc[0]["history"] == "unknown"
    assert doc[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert qos_yaml.parse_profiles(text) == [SENSOR_OFFER]
    # metadata version <= 8: enums as integers; Foxy Fast DDS "infinite"
    old = (
        "- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n  deadline:\n    sec: 2147483647\n"
        "    nsec: 4294967295\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n"
        "  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false\n"
    )
    p = qos_yaml.parse_profiles(old)[0]
    assert (p["reliability"], p["durability"], p["liveliness"]) == ("best_effort", "transient_local", "automatic")
    assert qos_yaml.duration_ns(p["deadline"]) == qos_yaml.INFINITE_NS
    assert qos_yaml.parse_profiles("") == []
    with pytest.raises(ValueError):
        qos_yaml.parse_profiles("- reliability: sometimes\n")


def test_qos_adaptation_follows_rosbag2():
    rel, be = qos_yaml.make_profile(), qos_yaml.make_profile(reliability="best_effort")
    latched = qos_yaml.make_profile(durability="transient_local", depth=1)
    req = qos_yaml.adapt_request_to_offers
    assert req([rel, rel])["reliability"] == "reliable"
    assert req([rel, be])["reliability"] == "best_effort"
    assert req([latched])["durability"] == "transient_local"
    assert req([latched, rel])["durability"] == "volatile"
    offer = qos_yaml.adapt_offer_to_recorded([latched, latched])
    assert offer["durability"] == "transient_local" and offer["depth"] == 10 and offer["history"] == "keep_last"
    assert qos_yaml.adapt_offer_to_recorded([latched, be]) == qos_yaml.make_profile()


# -- writer / readers -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_through_independent_readers(tmp_path, compression):
    bag = tmp_path / "bag"
    sent = write_bag(bag, compression=compression)
    mcap_file = bag / "bag_0.mcap"
    assert (bag / "metadata.yaml").is_file() and mcap_file.is_file()
    # rosbags: opens the bag directory, checks type hashes, decodes with its own Jazzy types
    got = {}
    with AnyReader([bag], default_typestore=TS) as reader:
        for conn in reader.connections:
            assert conn.ext.offered_qos_profiles[0].reliability.name.lower() == "reliable"
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append((reader.deserialize(raw, conn.msgtype), t))
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in sent.items()}
    for (a, ta), (b, tb) in zip(got["/cam"], sent["/cam"], strict=True):
        assert ta == tb and a.width == b.width and a.encoding == "rgb8" and np.array_equal(a.data, b.data)
    for (a, _), (b, _) in zip(got["/joints"], sent["/joints"], strict=True):
        assert list(a.name) == list(b.name) and np.array_equal(a.velocity, b.velocity)
    assert got["/twist"][5][0].twist.linear.x == pytest.approx(0.05)
    # mcap-ros2-support: decodes with the schema text stored in the file (our concatenated definition)
    decoded = list(read_ros2_messages(str(mcap_file)))
    assert len(decoded) == 3 * 20
    js = [m for m in decoded if m.channel.topic == "/joints"]
    assert js[3].ros_msg.position[0] == pytest.approx(0.3) and js[3].publish_time_ns == js[3].log_time_ns - 1000
    assert js[3].schema.encoding == "ros2msg" and js[3].schema.name == "sensor_msgs/msg/JointState"
    assert js[3].channel.metadata["topic_type_hash"] == HASHES["sensor_msgs/msg/JointState"]
    # rclpy's own deserializer on the raw bytes read back by our reader
    with Bag(bag) as ours:
        raw = [m for m in ours.messages(["/cam"])]
        assert len(raw) == 20 and raw[0].publish_time_ns == raw[0].log_time_ns - 1000
        img = deserialize_message(raw[7].data, Image)
        assert img.height == 48 and bytes(img.data) == bytes(sent["/cam"][7][0].data.tobytes())
        assert ours.topics["/joints"].offered_qos_profiles == [SENSOR_OFFER]


def test_file_records_match_rosbag2_storage_mcap(tmp_path):
    write_bag(tmp_path / "b", n=3)
    from mcap.reader import make_reader

    with open(tmp_path / "b" / "b_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == 9 and summary.chunk_indexes
        assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        md = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(md) == 1 and md[0].metadata["ROS_DISTRO"]
        serialized = yaml.safe_load(md[0].metadata["serialized_metadata"])
        assert serialized["version"] == 9 and serialized["message_count"] == 9
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["b_0.mcap"] and meta["files"][0]["message_count"] == 9
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == {
        "/cam": 3,
        "/joints": 3,
        "/twist": 3,
    }
    assert meta["topics_with_message_count"][0]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")


def test_split_by_size_and_duration(tmp_path):
    sent = write_bag(tmp_path / "s", n=40, compression="none", chunk_size=4096, max_bag_size=100_000)
    files = sorted((tmp_path / "s").glob("*.mcap"))
    assert len(files) > 2 and (tmp_path / "s" / "s_1.mcap").is_file()
    meta = bag_metadata.read(tmp_path / "s")
    assert meta.relative_file_paths == [f"s_{i}.mcap" for i in range(len(files))]
    assert sum(f.message_count for f in meta.files) == meta.message_count == 120
    with AnyReader([tmp_path / "s"], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 120
    with Bag(tmp_path / "s") as ours:
        got = [m.log_time_ns for m in ours.messages(["/joints"])]
        assert got == [t for _, t in sent["/joints"]]
    write_bag(tmp_path / "d", n=40, max_bag_duration_ns=10**8)  # 10 ms per message -> 0.1 s per file
    assert len(bag_metadata.read(tmp_path / "d").files) == 4
    assert info_dict(tmp_path / "d")["message_count"] == 120


def test_reads_bags_written_by_rosbags_rosbag2_writer(tmp_path):
    """A bag without our extras (no topic_type_hash from the graph, rosbags' own layout, metadata version 8)."""
    path = tmp_path / "ext"
    with RosbagsWriter(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/joints", "sensor_msgs/msg/JointState", typestore=TS)
        for i in range(5):
            w.write(conn, 10**18 + i * 10**6, cdr(joints(i), "sensor_msgs/msg/JointState"))
    with Bag(path) as bag:
        assert bag.topics["/joints"].message_count == 5 and bag.yaml_metadata.version == 8
        msgs = list(bag.messages())
        assert deserialize_message(msgs[4].data, JointState).position[0] == pytest.approx(0.4)
    assert "Count: 5" in info_text(path)


def test_parses_rosbag2_jazzy_metadata_yaml(tmp_path):
    text = """rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 1500000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 2
  topics_with_message_count:
    - topic_metadata:
        name: /chatter
        type: std_msgs/msg/String
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 7
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
      message_count: 2
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - b_0.mcap
  files:
    - path: b_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1700000000000000000
      duration:
        nanoseconds: 1500000000
      message_count: 2
  custom_data: ~
  ros_distro: jazzy
"""
    (tmp_path / "metadata.yaml").write_text(text)
    meta = bag_metadata.read(tmp_path)
    assert meta.topics[0].offered_qos_profiles[0]["depth"] == 7 and meta.duration_ns == 1_500_000_000
    assert meta.ros_distro == "jazzy" and meta.files[0].path == "b_0.mcap"


# -- errors and recovery ----------------------------------------------------------------------------------------
def test_truncated_corrupt_and_schemaless_files_fail_clearly(tmp_path):
    write_bag(tmp_path / "b", n=30, chunk_size=8192)
    data = (tmp_path / "b" / "b_0.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TruncatedBagError, match="truncated or not closed.*recover"):
        Bag(cut)
    notmcap = tmp_path / "x.mcap"
    notmcap.write_bytes(b"hello world, not a bag" * 10)
    with pytest.raises(CorruptBagError, match="not an MCAP file"):
        Bag(notmcap)
    # a byte flipped inside a compressed chunk: the summary is fine, the chunk is not
    bad = bytearray(data)
    bad[len(data) // 3] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    with pytest.raises(CorruptBagError, match="corrupt chunk"), Bag(tmp_path / "bad.mcap") as b:
        list(b.messages())
    # a channel whose schema is not in the file
    with open(tmp_path / "noschema.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        ch = w.register_channel("/orphan", "cdr", schema_id=42, metadata={})
        w.add_message(ch, log_time=1, data=b"\x00\x01\x00\x00", publish_time=1)
        w.finish()
    with pytest.raises(MissingSchemaError, match="/orphan"):
        Bag(tmp_path / "noschema.mcap")


def test_recover_reports_what_an_unfinished_file_holds(tmp_path):
    write_bag(tmp_path / "b", n=60, chunk_size=8192)
    data = (tmp_path / "b" / "b_0.mcap").read_bytes()
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "k_0.mcap").write_bytes(data[: int(len(data) * 0.6)])  # as after kill -9, mid chunk
    report = recover(tmp_path / "k", output=tmp_path / "fixed")
    f = report.files[0]
    assert not f.complete and f.error and 0 < f.messages < 180
    assert f.bytes_read <= f.size
    assert "NOT closed" in report.text() and "lost after byte" in report.text()
    with AnyReader([tmp_path / "fixed"], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == f.messages
    full = recover(tmp_path / "b")
    assert full.files[0].complete and full.messages == 180
