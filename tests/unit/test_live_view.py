"""The live view's core without a graph: the rate limit, the JPEG, what is forwarded and which ROS inputs a set
of watched channels needs, the overlay and marker geometry (against coordinates computed here independently),
the shipped parameter file and the layout file.

Run: scripts/run.sh python -m pytest tests/unit/test_live_view.py -q
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from spray_core.config import describe, from_values, params_file_values
from spray_core.errors import InvalidInputError
from spray_core.ros import topics
from spray_live_view import layout, overlay, streams
from spray_live_view.config import LiveViewConfig
from spray_live_view.imaging import RateLimiter, encode_jpeg

ROOT = Path(__file__).resolve().parents[2]
YAML = ROOT / "src" / "spray_live_view" / "config" / "live_view.yaml"


# rate limit ------------------------------------------------------------------------------------------------------
def passes(limiter, times):
    return np.array([t for t in times if limiter.ready(t)])


def test_rate_limit_holds_the_rate_of_a_faster_jittery_source():
    rng = np.random.default_rng(3)
    times = np.arange(0.0, 20.0, 1 / 30) + rng.uniform(-0.004, 0.004, 600)
    sent = passes(RateLimiter(10.0), times)
    assert 199 <= len(sent) <= 202  # 10 Hz over 20 s
    assert np.diff(sent).min() >= 0.05 - 1e-9  # never closer than half a period
    for start in np.arange(0.0, 19.0, 0.37):  # any window T: at most T * rate + 2
        for T in (0.2, 0.5, 1.0):
            n = np.count_nonzero((sent >= start) & (sent < start + T))
            assert n <= 10.0 * T + 2


def test_rate_limit_passes_every_frame_of_a_slower_source_and_survives_a_gap():
    limiter = RateLimiter(10.0)
    times = list(np.arange(0.0, 5.0, 0.25)) + list(np.arange(60.0, 61.0, 1 / 30))
    sent = passes(limiter, times)
    assert np.all(np.isin(np.arange(0.0, 5.0, 0.25), sent))
    after_gap = sent[sent >= 60.0]
    assert 10 <= len(after_gap) <= 11  # no burst after the gap, the rate again
    assert limiter.passed == len(sent) and limiter.skipped == len(times) - len(sent)


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), float("inf")])
def test_rate_limit_refuses_a_bad_rate(rate):
    with pytest.raises(ValueError, match="positive"):
        RateLimiter(rate)


# JPEG ------------------------------------------------------------------------------------------------------------
def smooth_rgb(h=480, w=640):
    v, u = np.mgrid[0:h, 0:w]
    r = 128 + 100 * np.sin(u / 40.0)
    g = 128 + 100 * np.cos(v / 30.0)
    b = (u + v) * 200.0 / (h + w)
    return np.dstack([r, g, b]).clip(0, 255).astype(np.uint8)


def test_jpeg_decodes_to_the_image_in_rgb_order():
    img = smooth_rgb()
    data = encode_jpeg(img, 95)
    assert data[:2] == b"\xff\xd8"  # JPEG SOI
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert decoded.shape == img.shape
    assert np.abs(decoded.astype(int) - img.astype(int)).mean() < 2.0
    red = np.zeros((32, 48, 3), np.uint8)
    red[..., 0] = 255  # RGB red: must decode red, not blue
    bgr = cv2.imdecode(np.frombuffer(encode_jpeg(red, 90), np.uint8), cv2.IMREAD_COLOR)
    assert bgr[..., 2].mean() > 240 and bgr[..., 0].mean() < 15


def test_jpeg_quality_trades_size_and_grey_images_stay_grey():
    img = smooth_rgb() + np.random.default_rng(0).integers(0, 20, (480, 640, 3), dtype=np.uint8)
    assert len(encode_jpeg(img, 30)) < len(encode_jpeg(img, 75)) < len(encode_jpeg(img, 95))
    grey = img[..., 1].copy()
    decoded = cv2.imdecode(np.frombuffer(encode_jpeg(grey, 90), np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == grey.shape


@pytest.mark.parametrize(
    "pixels, quality",
    [
        (np.zeros((4, 4, 3), np.uint8), 0),
        (np.zeros((4, 4, 3), np.uint8), 101),
        (np.zeros((4, 4, 3), np.uint8), 50.0),
        (np.zeros((4, 4, 3), np.uint16), 50),
        (np.zeros((4, 4, 4), np.uint8), 50),
        (np.zeros((0, 4, 3), np.uint8), 50),
    ],
)
def test_jpeg_refuses_bad_input(pixels, quality):
    with pytest.raises(InvalidInputError):
        encode_jpeg(pixels, quality)


# what is served -------------------------------------------------------------------------------------------------
def test_channels_are_unique_and_never_raw_images_or_the_joint_command():
    names = streams.channel_topics()
    assert len(names) == len(set(names))
    assert not set(streams.NOT_SERVED) & set(names)
    assert {topics.ROOT.HAND_IMAGE + "/compressed", topics.SCENE_IMAGE + "/compressed"} <= set(names)
    assert {topics.TF, topics.TF_STATIC, topics.ROBOT_DESCRIPTION, topics.ROOT.JOINT_STATES, topics.ROOT.PATH} <= set(
        names
    )
    with pytest.raises(ValueError, match="twice"):
        streams.channel_topics(forwards=streams.FORWARDS + (streams.FORWARDS[0],))


def test_ros_inputs_follow_the_watched_channels():
    assert streams.ros_inputs([]) == set()
    assert streams.ros_inputs([topics.ROOT.HAND_IMAGE + "/compressed"]) == {topics.ROOT.HAND_IMAGE}
    assert streams.ros_inputs([streams.HAND_OVERLAY]) == {topics.ROOT.FEATURES, topics.ROOT.IMAGE_WAYPOINTS}
    assert streams.ros_inputs([streams.SPRAY_MARKERS, topics.ROOT.JOINT_STATES]) == {
        topics.truth_topic("nozzle"),
        topics.truth_topic("spray_spot"),
        topics.ROOT.NOZZLE,
        topics.ROOT.JOINT_STATES,
    }
    assert streams.ros_inputs(["/not/a/channel"]) == set()
    every = streams.ros_inputs(streams.channel_topics())
    assert not every & {topics.ROOT.JOINT_VELOCITY_CMD}
    for topic in every:  # every input has a type
        assert streams.ros_type(topic).count("/") == 2
    with pytest.raises(KeyError):
        streams.ros_type("/nope")


def test_several_arms_each_in_its_namespace_beside_what_they_share():
    two = streams.Catalogue.of(("arm_front", "arm_rear"))
    names = two.channel_topics()  # unique, or it raises
    front, rear = topics.ArmTopics("/arm_front"), topics.ArmTopics("/arm_rear")
    for arm in (front, rear):
        assert {arm.HAND_IMAGE + "/compressed", arm.JOINT_STATES, arm.TASK_STATE, arm.ARM_CROPS} <= set(names)
        assert {arm.HAND_IMAGE, arm.JOINT_VELOCITY_CMD} <= set(two.not_served)
    assert not set(two.not_served) & set(names)
    # the root namespace's arm topics are no channels of a robot of named arms: nothing publishes them
    assert not {topics.ROOT.HAND_IMAGE + "/compressed", topics.ROOT.JOINT_STATES, streams.HAND_OVERLAY} & set(names)
    # shared once: the scene camera, the crops and the scheduler's decisions, /tf, the row's truth
    for shared in (topics.SCENE_IMAGE + "/compressed", topics.CROPS, topics.SCHEDULER_DECISIONS, topics.TF):
        assert names.count(shared) == 1, shared
    assert topics.SCHEDULER_DECISIONS not in streams.channel_topics()  # one arm: no scheduler
    # each arm's computed channels read that arm's inputs, its truth the simulator's for it (the first arm's
    # under /sim/truth itself, as spray_sim publishes it)
    assert two.ros_inputs(["/arm_rear/live_view/hand_overlay"]) == {rear.FEATURES, rear.IMAGE_WAYPOINTS}
    assert two.ros_inputs(["/arm_rear/live_view/spray_markers"]) == {
        "/sim/truth/arm_rear/nozzle",
        "/sim/truth/arm_rear/spray_spot",
        rear.NOZZLE,
    }
    assert two.ros_inputs(["/arm_front/live_view/spray_markers"]) == {
        topics.truth_topic("nozzle"),
        topics.truth_topic("spray_spot"),
        front.NOZZLE,
    }
    assert two.ros_inputs([rear.HAND_IMAGE + "/compressed"]) == {rear.HAND_IMAGE}
    assert two.ros_type(rear.HAND_IMAGE) == "sensor_msgs/msg/Image"
    assert two.ros_type("/sim/truth/arm_rear/spray_error") == "geometry_msgs/msg/Vector3Stamped"
    # one arm: the catalogue of before, unchanged names
    assert streams.Catalogue.of(("",)).channel_topics() == streams.channel_topics()


def test_every_schema_is_the_installed_definition():
    from spray_bag.definitions import DefinitionCache, split_full_text
    from spray_bag.errors import UnknownTypeError

    defs = DefinitionCache()
    types = {f.type_name for f in streams.FORWARDS} | {"sensor_msgs/msg/CompressedImage"}
    types |= {d.schema for d in streams.DERIVED if "/" in d.schema}
    built = 0
    for name in sorted(types):
        try:
            text = defs.full_text(name)
        except UnknownTypeError:
            assert name.startswith("tf2_msgs/"), name  # built in this workspace by another package
            continue
        built += 1
        package, _, msg = name.split("/")
        root = split_full_text(text)[""]
        files = [Path(p) / "share" / package / "msg" / f"{msg}.msg" for p in os.environ["AMENT_PREFIX_PATH"].split(":")]
        assert root == next(f for f in files if f.is_file()).read_text()
    assert built >= len(types) - 1


# overlay geometry -----------------------------------------------------------------------------------------------
def features(**kw):
    base = dict(stamp_ns=10_000_000_000, status=overlay.STATUS_OK, xg=300.0, yg=200.0, size=80.0, orientation=0.3)
    base.update(kw)
    return overlay.Features(**base)


PLAN = overlay.Plan(9_900_000_000, ((310.0, 210.0, 82.0), (315.0, 230.0, 90.0), (319.5, 262.0, 100.0)))


def test_overlay_draws_s_as_its_equivalent_disc_with_its_axis():
    f = features()
    ov = overlay.hand_overlay(f, None, 0.5)
    (s,) = ov.circles
    assert s.center == (300.5, 200.5) and s.diameter == 80.0 and s.color == overlay.S_COLOR
    (axis,) = ov.lines
    R = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    ends = [np.array([300.5, 200.5]) + R @ np.array([sign * 40.0, 0.0]) for sign in (-1, 1)]
    np.testing.assert_allclose(np.array(axis.points), np.array(ends), atol=1e-9)
    assert axis.kind == "segments" and ov.stamp_ns == f.stamp_ns
    assert [t.text for t in ov.texts] == ["tracking", "s"]


def test_overlay_draws_s_star_and_the_image_path_of_a_fresh_plan():
    ov = overlay.hand_overlay(features(), PLAN, 0.5)
    goal = ov.circles[1]
    assert goal.center == (320.0, 262.5) and goal.diameter == 100.0 and goal.color == overlay.GOAL_COLOR
    path = next(line for line in ov.lines if line.kind == "strip")
    assert path.points == ((310.5, 210.5), (315.5, 230.5), (320.0, 262.5))
    assert "s - s* = (-19.5, -62.0, -20.0) px" in [t.text for t in ov.texts]
    assert overlay.feature_error(features(), PLAN, 0.5) == pytest.approx((-19.5, -62.0, -20.0))


def test_a_stale_plan_or_no_target_draws_no_goal_and_no_error():
    stale = overlay.hand_overlay(features(stamp_ns=PLAN.stamp_ns + 600_000_000), PLAN, 0.5)
    assert len(stale.circles) == 1 and all(line.kind == "segments" for line in stale.lines)
    assert overlay.feature_error(features(stamp_ns=PLAN.stamp_ns + 600_000_000), PLAN, 0.5) is None
    lost = overlay.hand_overlay(features(status=overlay.STATUS_NO_TARGET), PLAN, 0.5)
    assert [c.color for c in lost.circles] == [overlay.GOAL_COLOR]  # s* still shown, s not
    assert lost.texts[0].text == "no target"
    assert overlay.feature_error(features(status=overlay.STATUS_NO_TARGET), PLAN, 0.5) is None
    border = overlay.hand_overlay(features(status=overlay.STATUS_TOUCHES_BORDER), None, 0.5)
    assert border.circles[0].color == overlay.S_BORDER_COLOR and border.texts[0].text == "touches border"
    nan = overlay.hand_overlay(features(xg=float("nan")), overlay.Plan(0, ()), 0.5)
    assert nan.circles == () and overlay.feature_error(features(), overlay.Plan(PLAN.stamp_ns, ()), 0.5) is None


def test_spray_markers():
    nozzle, spot = ("odom", (1.0, -0.4, 0.3)), ("odom", (1.0, -0.41, 0.05))
    open_ = overlay.spray_markers(nozzle, spot, True)
    assert [type(m).__name__ for m in open_] == ["Sphere", "Sphere", "Segment"]
    assert open_[0].color == overlay.NOZZLE_OPEN_COLOR and open_[2].start == nozzle[1] and open_[2].end == spot[1]
    closed = overlay.spray_markers(nozzle, spot, False)
    assert [m.name for m in closed] == ["nozzle", "spray_spot"] and closed[0].color == overlay.NOZZLE_CLOSED_COLOR
    assert [m.name for m in overlay.spray_markers(nozzle, ("base_link", spot[1]), True)] == ["nozzle", "spray_spot"]
    assert overlay.spray_markers(("odom", (float("nan"), 0.0, 0.0)), None, True) == []


def test_marker_messages_carry_the_shapes():
    from visualization_msgs.msg import Marker

    from spray_live_view.live_view_node import marker_array

    shapes = overlay.spray_markers(("odom", (1.0, -0.4, 0.3)), ("odom", (1.0, -0.41, 0.05)), True)
    arr = marker_array(shapes, None)
    sphere, spot, line = arr.markers
    assert (sphere.ns, sphere.type, sphere.header.frame_id) == ("nozzle", Marker.SPHERE, "odom")
    assert (sphere.pose.position.x, sphere.pose.position.z, sphere.scale.x) == (1.0, 0.3, overlay.NOZZLE_DIAMETER)
    assert spot.scale.z == overlay.SPOT_DIAMETER
    assert line.type == Marker.LINE_LIST and [(p.y, p.z) for p in line.points] == [(-0.4, 0.3), (-0.41, 0.05)]
    assert sphere.lifetime.nanosec + sphere.lifetime.sec * 10**9 == 500_000_000


# configuration and layout ---------------------------------------------------------------------------------------
def test_the_yaml_lists_exactly_the_settings_and_listens_on_loopback():
    values = params_file_values(YAML, "live_view")
    assert set(values) == {s.name for s in describe(LiveViewConfig)}
    cfg = from_values(LiveViewConfig, values, where=str(YAML))
    assert cfg.host == "127.0.0.1" == LiveViewConfig().host and cfg.port == 8765
    for s in describe(LiveViewConfig):
        assert s.description and "\n" not in s.description
    with pytest.raises(ValueError, match="host"):
        from_values(LiveViewConfig, {"host": " "})


def test_the_layout_file_is_the_generated_one_and_reads_only_served_channels():
    path = ROOT / "src" / "spray_live_view" / "layouts" / "spray_layout.json"
    assert path.read_text() == layout.render(), "rerun: scripts/run.sh python -m spray_live_view.layout"
    assert layout.main(["--check"]) == 0, "rerun: scripts/run.sh python -m spray_live_view.layout"
    doc = json.loads(path.read_text())
    assert sorted(layout.panel_ids(doc["layout"])) == sorted(doc["configById"])
    assert {pid.split("!")[0] for pid in doc["configById"]} == {"3D", "Image", "Plot", "StateTransitions"}
    read = layout.read_topics(doc)
    assert read <= set(streams.channel_topics()), read - set(streams.channel_topics())
    assert {streams.HAND_OVERLAY, streams.FEATURE_ERROR, topics.ROBOT_DESCRIPTION} <= read


def test_the_two_arm_layout_shows_each_arm_and_reads_only_its_served_channels():
    from spray_core.robot import RobotGeometry

    arms = RobotGeometry.load("robot_two_arms.yaml").arm_names
    doc = json.loads(layout.TWO_ARM_LAYOUT_FILE.read_text())
    assert doc == layout.layout(arms)
    assert sorted(layout.panel_ids(doc["layout"])) == sorted(doc["configById"])
    served = set(streams.Catalogue.of(arms).channel_topics())
    read = layout.read_topics(doc)
    assert read <= served, read - served
    for arm in arms:  # each arm's hand image with its overlay, its errors, joints and task state
        assert doc["configById"][f"Image!hand_{arm}"]["imageMode"]["annotations"] == {
            f"/{arm}/live_view/hand_overlay": {"visible": True}
        }
        assert {f"/{arm}/live_view/feature_error", f"/{arm}/joint_states", f"/{arm}/planner/task_state"} <= read
    colors = [p["color"] for p in doc["configById"]["Plot!feature_error"]["paths"]]
    assert len(colors) == len(set(colors)) == 3 * len(arms)


# the overlay as sent: foxglove.ImageAnnotations (protobuf), read back with a decoder of the wire format here
def varint(buf: bytes, i: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        b = buf[i]
        value |= (b & 0x7F) << shift
        i, shift = i + 1, shift + 7
        if not b & 0x80:
            return value, i


def pb_fields(buf: bytes) -> dict[int, list]:
    """{field number: [values]} of one protobuf message: varints as int, fixed64 as double, bytes as bytes."""
    out, i = {}, 0
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 1:
            value, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = varint(buf, i)
            value, i = bytes(buf[i : i + n]), i + n
        elif wire == 5:
            value, i = struct.unpack_from("<f", buf, i)[0], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def test_the_overlay_message_carries_the_shapes():
    from spray_live_view.live_view_node import annotations_message

    ov = overlay.hand_overlay(features(stamp_ns=10_250_000_000), PLAN, 0.5)
    # foxglove.ImageAnnotations: circles 1, points 2, texts 3; CircleAnnotation: timestamp 1, position 2,
    # diameter 3; Point2: x 1, y 2; Timestamp: seconds 1, nanos 2; PointsAnnotation: type 2, points 3
    msg = pb_fields(annotations_message(ov).encode())
    assert (len(msg[1]), len(msg[2]), len(msg[3])) == (len(ov.circles), len(ov.lines), len(ov.texts))
    for raw, circle in zip(msg[1], ov.circles, strict=True):
        c = pb_fields(raw)
        stamp, pos = pb_fields(c[1][0]), pb_fields(c[2][0])
        assert (stamp[1][0], stamp[2][0]) == (10, 250_000_000)
        assert (pos[1][0], pos[2][0], c[3][0]) == (*circle.center, circle.diameter)
    strip = next(pb_fields(raw) for raw in msg[2] if pb_fields(raw).get(2) == [3])  # LINE_STRIP = 3
    assert [(pb_fields(p)[1][0], pb_fields(p)[2][0]) for p in strip[3]] == list(ov.lines[1].points)
    texts = [pb_fields(raw) for raw in msg[3]]
    assert any(b"s - s* = (" in t[3][0] for t in texts if 3 in t)
