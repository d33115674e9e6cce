"""spray_core.ros: conversions (every bad-image case), topics, QoS, diagnostics, parameter helpers.

Run: scripts/run.sh python -m pytest tests/unit/test_ros_conversions.py -q
The parameter tests create real rclpy nodes in-process, in a domain of their own (tests/conftest.py)
with localhost discovery.
"""

import array
import math
import os

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.lens import LensModel
from spray_core.ros import qos, topics
from spray_core.ros.conversions import (
    ImageFormatError,
    array_to_image,
    array_to_twist_stamped,
    camera_info_to_camera,
    camera_info_to_lens,
    camera_to_camera_info,
    image_to_array,
    ns_to_stamp,
    stamp_to_ns,
    stamp_to_sec,
    twist_stamped_to_array,
)
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.params import (
    ParameterError,
    ParamSpec,
    check_unknown_parameters,
    declare_parameters,
    load_yaml_parameters,
)

RNG = np.random.default_rng(42)


def rgb(h=5, w=7):
    return RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)


def raw_image(encoding, width, height, step, data):
    msg = Image()
    msg.encoding, msg.width, msg.height, msg.step = encoding, width, height, step
    msg.data = array.array("B", bytes(data))
    return msg


# Time ---------------------------------------------------------------------------------------------------


def test_stamp_conversions():
    t = ns_to_stamp(12_345_678_901)
    assert (t.sec, t.nanosec) == (12, 345_678_901)
    assert stamp_to_ns(t) == 12_345_678_901
    assert stamp_to_sec(t) == pytest.approx(12.345678901)
    assert stamp_to_ns(ns_to_stamp(0)) == 0
    assert stamp_to_ns(Time(sec=3, nanosec=999_999_999)) == 3_999_999_999
    with pytest.raises(InvalidInputError):
        ns_to_stamp(-1)


# Images -------------------------------------------------------------------------------------------------


def test_rgb8_round_trip_is_a_view_of_the_message():
    a = rgb()
    msg = array_to_image(a, "rgb8", stamp=5_000_000_123, frame_id="hand_camera_optical")
    assert (msg.width, msg.height, msg.step, msg.encoding) == (7, 5, 21, "rgb8")
    assert msg.header.frame_id == "hand_camera_optical" and stamp_to_ns(msg.header.stamp) == 5_000_000_123
    assert isinstance(msg.data, array.array) and msg.data.typecode == "B"
    # Independent reference: the message bytes are the row-major RGB pixels.
    assert bytes(msg.data) == a.tobytes()
    out = image_to_array(msg)
    assert out.shape == (5, 7, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, a)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))
    copy = image_to_array(msg, copy=True)
    assert not np.shares_memory(copy, np.frombuffer(msg.data, np.uint8))


def test_bgr8_swaps_channels_in_the_message_and_back():
    a = rgb()
    msg = array_to_image(a, "bgr8")
    data = np.frombuffer(msg.data, np.uint8).reshape(5, 7, 3)
    assert data[2, 3].tolist() == a[2, 3, ::-1].tolist()
    np.testing.assert_array_equal(image_to_array(msg), a)
    # A bgr8 message built by hand: pixel (0,0) is B=1, G=2, R=3.
    hand = raw_image("bgr8", 1, 1, 3, [1, 2, 3])
    assert image_to_array(hand)[0, 0].tolist() == [3, 2, 1]


def test_mono8_round_trip():
    g = RNG.integers(0, 256, (4, 6), dtype=np.uint8)
    msg = array_to_image(g, "mono8")
    assert msg.step == 6
    np.testing.assert_array_equal(image_to_array(msg), g)
    np.testing.assert_array_equal(image_to_array(array_to_image(g[:, :, None], "mono8")), g)


@pytest.mark.parametrize("encoding,channels", [("rgb8", 3), ("bgr8", 3), ("mono8", 1)])
def test_row_padding_is_skipped(encoding, channels):
    width, height, pad = 4, 3, 5
    step = width * channels + pad
    rows, expected = [], []
    for r in range(height):
        pixels = [(r * 50 + i) % 256 for i in range(width * channels)]
        rows += pixels + [255] * pad
        expected.append(pixels)
    out = image_to_array(raw_image(encoding, width, height, step, rows))
    ref = np.array(expected, dtype=np.uint8)
    if channels == 3:
        ref = ref.reshape(height, width, 3)
        if encoding == "bgr8":
            ref = ref[:, :, ::-1]
    else:
        ref = ref.reshape(height, width)
    np.testing.assert_array_equal(out, ref)


def test_serialized_image_round_trip():
    a = rgb(48, 64)
    msg = deserialize_message(serialize_message(array_to_image(a, "rgb8", frame_id="x")), Image)
    np.testing.assert_array_equal(image_to_array(msg), a)


def test_array_to_image_passes_strict_field_checks(monkeypatch):
    import sensor_msgs.msg._image as image_module

    monkeypatch.setattr(image_module, "ros_python_check_fields", "1")
    a = rgb(30, 40)
    msg = array_to_image(a, "bgr8")
    assert msg._check_fields  # the setter asserted the field type and values
    np.testing.assert_array_equal(image_to_array(msg), a)


def test_array_to_image_accepts_non_contiguous_input():
    a = rgb(10, 12)[::2, ::3]
    np.testing.assert_array_equal(image_to_array(array_to_image(a, "rgb8")), a)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(encoding="16UC1", width=2, height=2, step=4, data=[0] * 8), "encoding '16UC1'"),
        (dict(encoding="yuv422", width=3, height=2, step=6, data=[0] * 12), "odd"),
        (dict(encoding="yuv422_yuy2", width=2, height=2, step=3, data=[0] * 6), "smaller than width"),
        (dict(encoding="yuv422", width=2, height=2, step=4, data=[0] * 7), "truncated"),
        (dict(encoding="bayer_rggb8", width=4, height=3, step=4, data=[0] * 12), "odd"),
        (dict(encoding="bayer_grbg8", width=4, height=2, step=4, data=[0] * 9), "disagrees"),
        (dict(encoding="rgb16", width=2, height=2, step=12, data=[0] * 24), "unsupported"),
        (dict(encoding="", width=2, height=2, step=6, data=[0] * 12), "unsupported"),
        (dict(encoding="rgb8", width=0, height=2, step=0, data=[]), "zero size"),
        (dict(encoding="rgb8", width=2, height=0, step=6, data=[]), "zero size"),
        (dict(encoding="rgb8", width=2, height=2, step=6, data=[]), "empty"),
        (dict(encoding="rgb8", width=2, height=2, step=6, data=[0] * 11), "truncated"),
        (dict(encoding="mono8", width=4, height=4, step=4, data=[0] * 4), "truncated"),
        (dict(encoding="rgb8", width=2, height=2, step=6, data=[0] * 13), "disagrees"),
        (dict(encoding="rgb8", width=2, height=2, step=5, data=[0] * 10), "smaller than width"),
        (dict(encoding="mono8", width=3, height=2, step=0, data=[0] * 6), "smaller than width"),
        (dict(encoding="rgb8", width=2, height=2, step=8, data=[0] * 12), "truncated"),
    ],
)
def test_bad_images_raise_clear_errors(kwargs, match):
    with pytest.raises(ImageFormatError, match=match):
        image_to_array(raw_image(**kwargs))


def test_image_format_error_is_a_value_error():
    assert issubclass(ImageFormatError, ValueError)


@pytest.mark.parametrize(
    "array_,encoding,match",
    [
        (np.zeros((2, 2, 3), np.float32), "rgb8", "uint8"),
        (np.zeros((2, 2), np.uint8), "rgb8", r"\(H, W, 3\)"),
        (np.zeros((2, 2, 4), np.uint8), "bgr8", r"\(H, W, 3\)"),
        (np.zeros((2, 2, 3), np.uint8), "mono8", r"\(H, W\)"),
        (np.zeros((0, 2, 3), np.uint8), "rgb8", "zero size"),
        (np.zeros((2, 2, 3), np.uint8), "rgba8", "unsupported"),
    ],
)
def test_array_to_image_rejects_bad_arrays(array_, encoding, match):
    with pytest.raises(ImageFormatError, match=match):
        array_to_image(array_, encoding)


# Cameras ------------------------------------------------------------------------------------------------


def test_camera_info_round_trip_and_fields():
    cam = PinholeCamera(640, 480, 525.0, 520.0, 319.5, 239.5)
    info = camera_to_camera_info(cam, stamp=ns_to_stamp(7), frame_id="hand_camera_optical")
    assert info.distortion_model == "plumb_bob"
    assert list(info.d) == [0.0] * 5
    assert list(info.k) == [525.0, 0.0, 319.5, 0.0, 520.0, 239.5, 0.0, 0.0, 1.0]
    assert list(info.r) == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert list(info.p) == [525.0, 0.0, 319.5, 0.0, 0.0, 520.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert (info.width, info.height, info.header.frame_id) == (640, 480, "hand_camera_optical")
    back = camera_info_to_camera(deserialize_message(serialize_message(info), CameraInfo))
    assert back == cam


def _info(**kw):
    info = camera_to_camera_info(PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0))
    for k, v in kw.items():
        setattr(info, k, v)
    return info


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(k=[0.0] * 9), "all zeros"),
        (dict(k=[50.0, 0, 32.0, 0, math.nan, 24.0, 0, 0, 1.0]), "non-finite"),
        (dict(k=[math.inf, 0, 32.0, 0, 50.0, 24.0, 0, 0, 1.0]), "non-finite"),
        (dict(k=[50.0, 1.0, 32.0, 0, 50.0, 24.0, 0, 0, 1.0]), "skew"),
        (dict(k=[-50.0, 0, 32.0, 0, 50.0, 24.0, 0, 0, 1.0]), "focal"),
        (dict(width=0), "non-positive size"),
        (dict(height=0), "non-positive size"),
        (dict(d=[0.1, 0.0, 0.0, 0.0]), "needs 5 coefficients"),
        (dict(distortion_model="rational_polynomial", d=[0.1, 0.0, 0.0, 0.0, 0.0]), "needs 8 coefficients"),
        (dict(distortion_model="equidistant", d=[0.1, 0.0, 0.0, 0.0]), "unsupported distortion model"),
        (dict(d=[0.1, 0.0, 0.0, 0.0, 0.0], r=[2.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]), "not a rotation"),
        (dict(d=[0.1, 0.0, 0.0, 0.0, 0.0], p=[50.0, 1.0, 32.0, 0, 0, 50.0, 24.0, 0, 0, 0, 1.0, 0]), "skew"),
        (dict(d=[math.nan, 0.0, 0.0, 0.0, 0.0]), "non-finite"),
    ],
)
def test_bad_camera_info_raises(kw, match):
    with pytest.raises(InvalidInputError, match=match):
        camera_info_to_camera(_info(**kw))


def test_distorted_camera_info_gives_the_rectified_camera_of_p():
    info = _info(d=[-0.2, 0.05, 0.001, 0.0, 0.0])
    info.p = [45.0, 0.0, 31.0, 0.0, 0.0, 46.0, 23.0, 0.0, 0.0, 0.0, 1.0, 0.0]  # camera_calibration's new matrix
    lens = camera_info_to_lens(info)
    assert not lens.is_ideal and lens.coefficients == (-0.2, 0.05, 0.001, 0.0, 0.0)
    assert lens.camera == PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)
    assert camera_info_to_camera(info) == PinholeCamera(64, 48, 45.0, 46.0, 31.0, 23.0)
    info.p = [0.0] * 12  # P unset: the rectified image keeps K
    assert camera_info_to_camera(info) == lens.camera
    rational = _info(distortion_model="rational_polynomial", d=[0.1, 0.01, 0.0, 0.0, 0.0, 0.1, 0.01, 0.0])
    assert camera_info_to_lens(rational).model == "rational_polynomial"
    # zero D is no distortion whatever the model says (and an empty D too)
    assert camera_info_to_lens(_info(distortion_model="equidistant", d=[0.0] * 4)).is_ideal
    assert camera_info_to_lens(_info(d=[])).is_ideal


def test_camera_info_with_a_lens_round_trips():
    cam = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)
    lens = LensModel(cam, "rational_polynomial", (0.1, 0.01, 0.001, -0.001, 0.0, 0.05, 0.0, 0.0))
    info = deserialize_message(serialize_message(camera_to_camera_info(cam, lens=lens)), CameraInfo)
    assert info.distortion_model == "rational_polynomial" and len(info.d) == 8
    assert camera_info_to_lens(info) == lens
    with pytest.raises(InvalidInputError, match="another camera"):
        camera_to_camera_info(PinholeCamera(64, 48, 60.0, 60.0, 32.0, 24.0), lens=lens)


# Twists -------------------------------------------------------------------------------------------------


def test_twist_round_trip():
    v = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    msg = array_to_twist_stamped(v, stamp=ns_to_stamp(42), frame_id=topics.HAND_CAMERA_OPTICAL)
    assert isinstance(msg, TwistStamped)
    assert (msg.twist.linear.y, msg.twist.angular.z) == (-0.2, -0.6)
    assert msg.header.frame_id == "hand_camera_optical" and stamp_to_ns(msg.header.stamp) == 42
    np.testing.assert_array_equal(twist_stamped_to_array(msg), v)


def test_twist_errors():
    with pytest.raises(InvalidInputError, match="6 values"):
        array_to_twist_stamped([0.0] * 5)
    with pytest.raises(InvalidInputError, match="non-finite"):
        array_to_twist_stamped([0.0, 0.0, math.nan, 0.0, 0.0, 0.0])
    msg = TwistStamped()
    msg.twist.angular.x = math.inf
    with pytest.raises(InvalidInputError, match="non-finite"):
        twist_stamped_to_array(msg)


# Topics and QoS -----------------------------------------------------------------------------------------


def test_topic_names_match_the_architecture_page():
    # an arm's own topics are relative (its namespace moves them), the robot's shared ones absolute
    assert topics.HAND_IMAGE == "hand_camera/image_raw" and topics.SCENE_INFO == "/scene_camera/camera_info"
    assert topics.TWIST_CMD == "servo/twist_cmd" and topics.JOINT_VELOCITY_CMD == "arm/joint_velocity_cmd"
    assert topics.CROPS == "/perception/crops" and topics.ARM_CROPS == "perception/crops"
    assert topics.arm_topic("", topics.HAND_IMAGE) == "/hand_camera/image_raw"
    assert topics.arm_topic("/", topics.JOINT_STATES) == "/joint_states"
    assert (
        topics.ArmTopics("/arm_rear/").TWIST_CMD
        == "/arm_rear/servo/twist_cmd"
        == topics.arm_topic("arm_rear", topics.TWIST_CMD)
    )
    assert topics.ROOT.HAND_IMAGE == "/hand_camera/image_raw"
    assert topics.arm_topic("/arm_rear", topics.ARM_CROPS) == "/arm_rear/perception/crops"
    assert topics.arm_topic("arm_rear", topics.CLOCK) == "/clock"  # shared: unchanged
    acks = ["/perception/crops", "perception/crops", ""]
    assert topics.each_arm_topics(acks, ["/arm_front", "/arm_rear"]) == [
        "/perception/crops",
        "/arm_front/perception/crops",
        "/arm_rear/perception/crops",
        "",
    ]
    assert topics.each_arm_topics(acks, [""]) == ["/perception/crops", ""]  # one arm: the localizer's, once
    assert topics.each_arm_topics(None, [""]) == []
    assert topics.arm_frame("arm_rear/", topics.NOZZLE_LINK) == "arm_rear/nozzle_link"
    assert topics.arm_frame("arm_rear/", topics.BASE_LINK) == "base_link"
    assert topics.TRUTH_PREFIX == "/sim/truth" and topics.truth_topic("leaves") == "/sim/truth/leaves"
    shared = {topics.CLOCK, topics.SCENE_IMAGE, topics.SCENE_INFO, topics.CROPS, topics.PLATFORM_VELOCITY}
    shared |= {topics.SCHEDULER_DECISIONS, topics.ROBOT_DESCRIPTION, topics.TF, topics.TF_STATIC, topics.DIAGNOSTICS}
    assert {t for t in topics.ALL_TOPICS if t.startswith("/")} == shared
    assert len(set(topics.ALL_TOPICS)) == len(topics.ALL_TOPICS) == 21
    assert topics.ALL_FRAMES == (
        "odom",
        "base_link",
        "arm_base_link",
        "hand_camera_link",
        "hand_camera_optical",
        "nozzle_link",
        "scene_camera_link",
        "scene_camera_optical",
    )
    with open(os.path.join(os.path.dirname(__file__), "..", "..", "docs", "ARCHITECTURE.md")) as f:
        page = f.read()
    for name in topics.ALL_TOPICS:
        assert f"`{topics.arm_topic('', name)}`" in page, name
    for name in topics.ALL_FRAMES:
        assert f"`{name}`" in page, name


def test_qos_profiles():
    s = qos.SENSOR_QOS
    assert s.reliability == ReliabilityPolicy.RELIABLE and s.durability == DurabilityPolicy.VOLATILE
    assert (s.history, s.depth) == (qos_profile_sensor_data.history, qos_profile_sensor_data.depth)
    assert qos.COMMAND_QOS.reliability == ReliabilityPolicy.RELIABLE and qos.COMMAND_QOS.depth == 10
    assert qos.COMMAND_QOS.history == HistoryPolicy.KEEP_LAST
    assert qos.EVENT_QOS.depth == 50 and qos.EVENT_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert qos.LATCHED_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.LATCHED_QOS.depth == 1


# Nodes --------------------------------------------------------------------------------------------------


@pytest.fixture
def make_node(tmp_path, monkeypatch, ros_domain):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    made = []

    def factory(name, params_yaml=None, extra_args=()):
        args = ["--ros-args"]
        if params_yaml is not None:
            path = tmp_path / f"{name}.yaml"
            path.write_text(params_yaml)
            args += ["--params-file", str(path)]
        args += list(extra_args)
        ctx = rclpy.Context()
        rclpy.init(args=args, context=ctx, domain_id=ros_domain)
        node = rclpy.create_node(name, context=ctx)
        made.append((node, ctx))
        return node

    yield factory
    for node, ctx in made:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


SPECS = [
    ParamSpec("rate", 30.0, "frame rate, Hz", range=(1.0, 120.0)),
    ParamSpec("encoding", "rgb8", "image encoding", choices=("rgb8", "bgr8")),
    ("frame_id", "hand_camera_optical", "frame of the images"),
    ("threshold", 0.5, "segmentation threshold", (0.0, 1.0)),
    ("count", 3, "a count", (0, 10)),
    ("model", "a", "read-only model", None, True),
]


def test_declare_parameters_from_params_file(make_node):
    node = make_node("cam", "cam:\n  ros__parameters:\n    rate: 15\n    encoding: bgr8\n    count: 7\n")
    p = declare_parameters(node, SPECS)
    assert p.rate == 15.0 and isinstance(p.rate, float)  # an int in YAML accepted for a float parameter
    assert p["encoding"] == "bgr8" and p.count == 7 and p.threshold == 0.5
    assert p.frame_id == "hand_camera_optical"
    d = node.describe_parameter("rate")
    assert d.description == "frame rate, Hz" and d.type == ParameterType.PARAMETER_DOUBLE
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (1.0, 120.0)
    ci = node.describe_parameter("count").integer_range[0]
    assert (ci.from_value, ci.to_value) == (0, 10)
    assert "bgr8" in node.describe_parameter("encoding").additional_constraints
    assert node.describe_parameter("model").read_only
    # Later changes are checked against the range, the choices and read_only.
    assert not node.set_parameters([Parameter("rate", value=500.0)])[0].successful
    assert node.set_parameters([Parameter("rate", value=60.0)])[0].successful
    assert not node.set_parameters([Parameter("encoding", value="mono16")])[0].successful
    assert not node.set_parameters([Parameter("model", value="b")])[0].successful
    assert check_unknown_parameters(node, p.names()) == []


def test_dict_specs(make_node):
    node = make_node("dictnode")
    specs = {"gain": (2.0, "a gain", (0.0, 5.0)), "mode": {"default": "x", "choices": ["x"]}}
    p = declare_parameters(node, specs)
    assert p == {"gain": 2.0, "mode": "x"}


@pytest.mark.parametrize(
    "yaml_text,match",
    [
        ("bad:\n  ros__parameters:\n    rate: 500.0\n", "rate"),
        ("bad:\n  ros__parameters:\n    encoding: mono16\n", "not one of"),
        ("bad:\n  ros__parameters:\n    rate: fast\n", "wrong type"),
    ],
)
def test_bad_overrides_raise(make_node, yaml_text, match):
    node = make_node("bad", yaml_text)
    with pytest.raises(ParameterError, match=match):
        declare_parameters(node, SPECS)


def test_bad_specs_raise():
    with pytest.raises(ParameterError):
        ParamSpec("x", 1.0, range=(2.0, 1.0))
    with pytest.raises(ParameterError):
        ParamSpec("x", "a", choices=("b",))
    with pytest.raises(ParameterError):
        ParamSpec("x", "a", range=(0, 1))


def _spin_until(node, predicate, timeout=5.0):
    import time

    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        executor.spin_once(timeout_sec=0.05)
    executor.remove_node(node)
    return predicate()


def test_unknown_parameters_from_file_and_command_line_are_reported(make_node):
    node = make_node(
        "unk",
        "unk:\n  ros__parameters:\n    rate: 20.0\n    rtae: 1.0\n/**:\n  ros__parameters:\n    colour: red\n",
        extra_args=["-p", "bogus:=3"],
    )
    got = []
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, got.append, qos.EVENT_QOS)
    diag = DiagnosticsReporter(node, "parameters")
    p = declare_parameters(node, SPECS)
    assert p.rate == 20.0
    unknown = check_unknown_parameters(node, p.names(), diagnostics=diag)
    assert unknown == ["bogus", "colour", "rtae"]
    assert _spin_until(node, lambda: got)
    status = got[-1].status[0]
    assert status.level == DiagnosticStatus.ERROR and status.name == "unk: parameters"
    assert "rtae" in status.message and "bogus" in status.message


def test_use_sim_time_override_is_not_unknown(make_node):
    node = make_node("simt", "simt:\n  ros__parameters:\n    use_sim_time: true\n")
    assert check_unknown_parameters(node, []) == []


# YAML loader ----------------------------------------------------------------------------------------------


def test_load_yaml_parameters(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    rate: 10.0\n    shared: 1\n"
        "/ns/planner:\n  ros__parameters:\n    rate: 20.0\n    gains: {kp: 1.5, ki: 0.1}\n"
        "other:\n  ros__parameters:\n    rate: 99.0\n"
    )
    assert load_yaml_parameters(f, "planner") == {"rate": 20.0, "shared": 1, "gains.kp": 1.5, "gains.ki": 0.1}
    assert load_yaml_parameters(f, "other")["rate"] == 99.0
    assert load_yaml_parameters(f, "nobody") == {"rate": 10.0, "shared": 1}


def test_load_yaml_parameters_errors(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_yaml_parameters(tmp_path / "missing.yaml", "n")
    f = tmp_path / "p.yaml"
    f.write_text("n:\n  rate: 1.0\n")
    with pytest.raises(ParameterError, match="ros__parameters"):
        load_yaml_parameters(f, "n")
    f.write_text("a:\n  ros__parameters:\n    x: 1\n")
    with pytest.raises(ParameterError, match="no entry"):
        load_yaml_parameters(f, "n")
    f.write_text("a: [1, 2\n")
    with pytest.raises(ParameterError, match="not valid YAML"):
        load_yaml_parameters(f, "a")


# Diagnostics --------------------------------------------------------------------------------------------


class FakeLogger:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(("warn", text))

    def error(self, text):
        self.lines.append(("error", text))


class FakeNode:
    def __init__(self):
        self.logger = FakeLogger()
        self.published = []

    def get_name(self):
        return "extractor"

    def get_fully_qualified_name(self):
        return "/extractor"

    def get_logger(self):
        return self.logger

    def get_clock(self):
        from rclpy.clock import Clock

        return Clock()

    def create_publisher(self, msg_type, topic, qos_profile):
        assert (msg_type, topic) == (DiagnosticArray, "/diagnostics")
        node = self

        class Pub:
            def publish(self, msg):
                node.published.append(msg)

        return Pub()


def test_diagnostics_rate_limit_and_levels():
    now = [100.0]
    node = FakeNode()
    diag = DiagnosticsReporter(node, "image input", clock=lambda: now[0])
    assert diag.error("bad encoding", topic="/x", width=3.14159265)
    s = node.published[-1].status[0]
    assert (s.level, s.name, s.message, s.hardware_id) == (
        DiagnosticStatus.ERROR,
        "extractor: image input",
        "bad encoding",
        "/extractor",
    )
    assert {kv.key: kv.value for kv in s.values} == {"topic": "/x", "width": "3.14159"}
    assert node.logger.lines[-1][0] == "error" and "bad encoding" in node.logger.lines[-1][1]
    for _ in range(5):
        now[0] += 0.1
        assert not diag.error("bad encoding")
    assert len(node.published) == 1 and len(node.logger.lines) == 1
    now[0] += 0.6
    assert diag.error("bad encoding")
    values = {kv.key: kv.value for kv in node.published[-1].status[0].values}
    assert values["suppressed_repeats"] == "5" and "5 repeats suppressed" in node.logger.lines[-1][1]
    # A change of state is published at once, and so is the way back.
    assert diag.ok("running")
    assert diag.error("bad encoding")
    assert diag.warn("slow", latency_ms=40.0)
    assert node.logger.lines[-1][0] == "warn"
    assert [p.status[0].level for p in node.published[-3:]] == [
        DiagnosticStatus.OK,
        DiagnosticStatus.ERROR,
        DiagnosticStatus.WARN,
    ]
    assert diag.suppressed_total == 5 and diag.published_total == 5


def test_diagnostics_throttle_per_error_with_its_own_count():
    """Two errors that alternate at 30 Hz for 3 s: each is published about once a second (not at frame rate), and
    each publication carries the repeats of that same error since its own last publication."""
    now = [500.0]
    node = FakeNode()
    diag = DiagnosticsReporter(node, "image input", clock=lambda: now[0])
    calls = {"bad encoding": 0, "image too small": 0}
    for i in range(90):
        message = "bad encoding" if i % 2 == 0 else "image too small"
        calls[message] += 1
        diag.error(message)
        now[0] += 1 / 30
    by_message = {}
    for published in node.published:
        s = published.status[0]
        values = {kv.key: int(kv.value) for kv in s.values if kv.key == "suppressed_repeats"}
        by_message.setdefault(s.message, []).append(values.get("suppressed_repeats", 0))
    assert set(by_message) == set(calls)
    for message, counts in by_message.items():
        assert len(counts) in (3, 4), (message, counts)  # once a second over 3 s, not 45 times
        assert counts[0] == 0 and all(13 <= c <= 15 for c in counts[1:]), (message, counts)  # its own repeats
        # every call is either published or counted on that same message: nothing is attributed elsewhere
        assert len(counts) + sum(counts) + diag_pending(diag, message) == calls[message], (message, counts)
    assert len(node.logger.lines) == len(node.published) <= 8


def diag_pending(diag, message):
    """Repeats of an error suppressed since its last publication (they go out with its next one)."""
    return sum(st.suppressed for (level, m), st in diag._keys.items() if m == message)


def test_diagnostics_memory_is_bounded():
    now = [0.0]
    node = FakeNode()
    diag = DiagnosticsReporter(node, "input", clock=lambda: now[0], max_keys=50)
    for i in range(500):  # every message different (a value in the text): bounded by max_keys
        diag.warn(f"frame {i} late")
        now[0] += 0.01
    assert diag.tracked_keys <= 50 and len(node.published) == 500
    now[0] += 61.0  # not reported for a minute: forgotten
    diag.ok("running")
    assert diag.tracked_keys == 1


# Child processes ----------------------------------------------------------------------------------------


def test_child_env(tmp_path, monkeypatch):
    from spray_core.ros.process import child_env, workspace_library_dirs

    ws = tmp_path / "install" / "pkg"
    (ws / "lib").mkdir(parents=True)
    (ws / "lib" / "libpkg__rosidl_typesupport_c.so").write_bytes(b"")
    (tmp_path / "pure" / "lib").mkdir(parents=True)  # no shared library: not added
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{ws}:{tmp_path / 'pure'}:{tmp_path / 'missing'}")
    monkeypatch.setenv("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "1")
    monkeypatch.setenv("LD_LIBRARY_PATH", "/stale/venv/lib")
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/x.xml")
    assert workspace_library_dirs() == [str(ws / "lib")]
    env = child_env(17, FASTRTPS_DEFAULT_PROFILES_FILE=None, EXTRA=3)
    assert "_ROS_WHEELS_BOOTSTRAP_COMPLETE" not in env and "FASTRTPS_DEFAULT_PROFILES_FILE" not in env
    assert env["LD_LIBRARY_PATH"] == str(ws / "lib")
    assert (env["ROS_DOMAIN_ID"], env["ROS_AUTOMATIC_DISCOVERY_RANGE"]) == ("17", "LOCALHOST")
    assert env["EXTRA"] == "3"


def test_joint_state_reader_takes_the_joints_in_any_order_and_checks_them():
    from sensor_msgs.msg import JointState

    from spray_core.errors import InvalidInputError
    from spray_core.ros.conversions import JointStateReader

    reader = JointStateReader(("a", "b"))
    msg = JointState(name=["x", "b", "a"], position=[9.0, 2.0, 1.0], velocity=[0.0, 0.2, 0.1])
    q, qd = reader.read(msg)
    assert q.tolist() == [1.0, 2.0] and qd.tolist() == [0.1, 0.2]
    q, qd = reader.read(JointState(name=["a", "b"], position=[3.0, 4.0]))  # new order, no velocities
    assert q.tolist() == [3.0, 4.0] and qd is None
    for bad in (
        JointState(name=["a"], position=[1.0]),
        JointState(name=["a", "b"], position=[1.0]),
        JointState(name=["a", "b"], position=[1.0, float("nan")]),
    ):
        with pytest.raises(InvalidInputError):
            reader.read(bad)


@pytest.mark.parametrize(
    "encoding, shape, frame",
    [("rgb8", (480, 640, 3), "hand_camera_optical"), ("mono8", (5, 7), ""), ("bgr8", (3, 2, 3), "x")],
)
def test_an_image_read_from_its_bytes_equals_the_deserialized_one(encoding, shape, frame):
    from rclpy.serialization import deserialize_message, serialize_message

    from spray_core.ros.conversions import parse_image_cdr

    rng = np.random.default_rng(0)
    msg = array_to_image(rng.integers(0, 255, shape, dtype=np.uint8), encoding, stamp=123_456_789_012, frame_id=frame)
    data = serialize_message(msg)
    raw = parse_image_cdr(data)
    ref = deserialize_message(data, Image)
    assert (raw.header.stamp.sec, raw.header.stamp.nanosec, raw.header.frame_id) == (
        ref.header.stamp.sec,
        ref.header.stamp.nanosec,
        ref.header.frame_id,
    )
    assert (raw.height, raw.width, raw.encoding, raw.step) == (ref.height, ref.width, ref.encoding, ref.step)
    np.testing.assert_array_equal(image_to_array(raw), image_to_array(ref))
    for cut in (3, 10, 40, len(data) - 1):
        with pytest.raises(ImageFormatError):
            parse_image_cdr(data[:cut])


def test_feature_status_codes_equal_the_message_constants():
    from spray_core.features import FeatureStatus
    from spray_interfaces.msg import MomentFeatures

    assert [(s.name, int(s)) for s in FeatureStatus] == [
        ("OK", MomentFeatures.STATUS_OK),
        ("NO_TARGET", MomentFeatures.STATUS_NO_TARGET),
        ("TOUCHES_BORDER", MomentFeatures.STATUS_TOUCHES_BORDER),
    ]
