"""spray_interfaces messages: build products, serialization, delivery between two processes; the Fast DDS
profile; the rosidl export-path fix of setup.

Run: scripts/run.sh python -m pytest tests/integration/test_interfaces.py -q
"""

import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from spray_core.ros.process import child_env, stop_process

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "src" / "spray_core" / "config" / "fastdds_profile.xml"
FIX_SCRIPT = ROOT / "scripts" / "fix_rosidl_cmake_paths.py"


def sample_messages():
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point

    from spray_interfaces.msg import Crop, CropArray, MomentFeatures, SprayTaskState

    features = MomentFeatures(
        status=MomentFeatures.STATUS_TOUCHES_BORDER,
        xg=321.5,
        yg=-12.25,
        size=88.0,
        area=5000.5,
        orientation=-0.7,
        mu20=1e6,
        mu11=-2.5e5,
        mu02=3e6,
        image_width=640,
        image_height=480,
        blob_id=4_000_000_000,
        processing_time=0.0042,
    )
    features.header.stamp = Time(sec=12, nanosec=345)
    features.header.frame_id = "hand_camera_optical"
    crops = CropArray(
        crops=[
            Crop(
                id=i,
                position=Point(x=0.1 * i, y=-0.2, z=0.0),
                diameter=0.05 + i,
                position_stddev=0.003,
                observations=i * 3,
                last_seen=Time(sec=i, nanosec=7),
            )
            for i in range(3)
        ]
    )
    crops.header.frame_id = "base_link"
    state = SprayTaskState(state="SPRAY", reason="nozzle over crop 2", crop_id=-1, nozzle_open=True)
    return [features, crops, state]


def test_interface_package_is_installed():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("spray_interfaces"))
    for name in ("MomentFeatures", "Crop", "CropArray", "SprayTaskState"):
        assert (share / "msg" / f"{name}.msg").is_file()
        assert (share / "msg" / f"{name}.idl").is_file()
    assert (Path(get_package_share_directory("spray_core")) / "config" / "fastdds_profile.xml").is_file()


def test_constants_and_fields():
    from spray_interfaces.msg import MomentFeatures

    assert MomentFeatures.STATUS_OK == 0 and MomentFeatures.STATUS_NO_TARGET == 1
    assert MomentFeatures.STATUS_TOUCHES_BORDER == 2
    fields = MomentFeatures.get_fields_and_field_types()
    assert fields["status"] == "uint8" and fields["blob_id"] == "uint32" and fields["xg"] == "double"


def test_serialization_round_trip():
    from rclpy.serialization import deserialize_message, serialize_message

    for msg in sample_messages():
        data = serialize_message(msg)
        assert isinstance(data, bytes) and len(data) > 0
        back = deserialize_message(data, type(msg))
        assert back == msg
    crops = sample_messages()[1]
    assert deserialize_message(serialize_message(crops), type(crops)).crops[2].id == 2


ECHO = textwrap.dedent("""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
    from spray_interfaces.msg import CropArray, MomentFeatures, SprayTaskState
    rclpy.init()
    node = rclpy.create_node("interfaces_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    for name, t in (("features", MomentFeatures), ("crops", CropArray), ("state", SprayTaskState)):
        pub = node.create_publisher(t, "/test_interfaces/out/" + name, qos)
        node.create_subscription(t, "/test_interfaces/in/" + name, lambda m, p=pub: p.publish(m), qos)
    print("READY", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
""")


def test_messages_travel_between_processes(ros_domain):
    """A child process echoes each message back; what returns equals what was sent."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    domain = ros_domain
    echo = subprocess.Popen(
        [sys.executable, "-c", ECHO], env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    ctx = rclpy.Context()
    try:
        assert echo.stdout.readline().strip() == "READY", echo.stderr.read()
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node("interfaces_test", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        sent = dict(zip(("features", "crops", "state"), sample_messages(), strict=True))
        got = {}
        pubs = {}
        for name, msg in sent.items():
            pubs[name] = node.create_publisher(type(msg), "/test_interfaces/in/" + name, qos)
            node.create_subscription(
                type(msg), "/test_interfaces/out/" + name, lambda m, n=name: got.setdefault(n, m), qos
            )
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(got) < len(sent):
            for name, pub in pubs.items():
                if name not in got and pub.get_subscription_count() > 0:
                    pub.publish(sent[name])
            executor.spin_once(timeout_sec=0.1)
        assert set(got) == set(sent)
        for name in sent:
            assert got[name] == sent[name], name
        node.destroy_node()
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
        stop_process(echo)


# Fast DDS profile ----------------------------------------------------------------------------------------

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_profile_content():
    root = ET.parse(PROFILE).getroot()
    descriptors = {d.find("f:transport_id", NS).text: d for d in root.iterfind(".//f:transport_descriptor", NS)}
    kinds = {tid: d.find("f:type", NS).text for tid, d in descriptors.items()}
    assert sorted(kinds.values()) == ["SHM", "UDPv4"]
    shm = next(d for d in descriptors.values() if d.find("f:type", NS).text == "SHM")
    frame = 1296 * 966 * 3
    assert int(shm.find("f:segment_size", NS).text) >= 3 * frame
    participant = root.find(".//f:participant", NS)
    assert participant.get("is_default_profile") == "true"
    assert participant.find("f:rtps/f:useBuiltinTransports", NS).text == "false"
    used = [t.text for t in participant.iterfind("f:rtps/f:userTransports/f:transport_id", NS)]
    assert sorted(used) == sorted(descriptors)


def test_profile_loads_without_parser_errors(ros_domain):
    """Fast DDS prints XMLPARSER errors (and ignores the profile) for a misspelt element; ours has none."""
    code = (
        "import rclpy; rclpy.init(); n = rclpy.create_node('profile_check'); "
        "print('NODE_OK', flush=True); n.destroy_node(); rclpy.shutdown()"
    )
    env = child_env(ros_domain, FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert "NODE_OK" in proc.stdout, proc.stderr
    assert "XMLPARSER" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr  # Fast DDS logs to stdout
    # The check itself can fail: a broken copy of the profile is reported.
    broken = PROFILE.read_text().replace("segment_size>", "segmentsize>")
    bad = Path(os.environ.get("TMPDIR", "/tmp")) / f"broken_profile_{os.getpid()}.xml"
    bad.write_text(broken)
    try:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(bad)
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        assert "XMLPARSER" in proc.stdout + proc.stderr
    finally:
        bad.unlink()


# Export-path fix -----------------------------------------------------------------------------------------

EXPORT = """set_target_properties(std_msgs::std_msgs__rosidl_generator_py PROPERTIES
  INTERFACE_INCLUDE_DIRECTORIES "{py};{np}"
  INTERFACE_LINK_LIBRARIES "std_msgs::std_msgs__rosidl_generator_c"
)
"""


def test_fix_rosidl_cmake_paths(tmp_path):
    import sysconfig

    import numpy

    cmake = tmp_path / "share" / "std_msgs" / "cmake"
    cmake.mkdir(parents=True)
    f = cmake / "export_std_msgs__rosidl_generator_pyExport.cmake"
    f.write_text(
        EXPORT.format(
            py="/opt/python/cp311-cp311/include/python3.11",
            np="/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include",
        )
    )
    run = [sys.executable, str(FIX_SCRIPT), "--prefix", str(tmp_path)]
    assert subprocess.run(run + ["--check"], capture_output=True).returncode == 1
    assert subprocess.run(run, capture_output=True).returncode == 0
    text = f.read_text()
    assert text == EXPORT.format(py=sysconfig.get_paths()["include"], np=numpy.get_include())
    mtime = f.stat().st_mtime_ns
    assert subprocess.run(run, capture_output=True).returncode == 0  # idempotent: nothing to rewrite
    assert f.stat().st_mtime_ns == mtime and f.read_text() == text
    assert subprocess.run(run + ["--check"], capture_output=True).returncode == 0


@pytest.mark.skipif(not (ROOT / ".venv").is_dir(), reason="needs the project venv")
def test_venv_export_files_are_fixed():
    """setup.sh ran the fix on this venv: no export file still points at the wheel build machine."""
    proc = subprocess.run(
        [str(ROOT / ".venv" / "bin" / "python"), str(FIX_SCRIPT), "--check"],
        env=child_env(),
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
