"""The live view node: the running spray graph served over the Foxglove WebSocket protocol (foxglove-sdk).

Serves (`streams.py`): both cameras as JPEG (sensor_msgs/CompressedImage on `<image topic>/compressed`, at
`jpeg_quality`, at most `hand_image_rate` / `scene_image_rate` frames per wall-clock second), the camera infos,
joint states, features, crops, platform velocity, twist, nozzle, driver status, the planned path and s_k*, the
task state, /diagnostics, the truth leaves / nozzle / spray spot / spray error, /tf, /tf_static and
/robot_description, all as the CDR bytes they arrive in with ros2msg schemas (the bag's definitions,
spray_bag.definitions); and computed channels: the hand image's overlay (foxglove.ImageAnnotations: s, s*, the
image path; `overlay.py`), the feature error s - s* and the spray markers (nozzle, spray spot, spray line).

Read-only: the server offers only the `time` capability (the sim clock, for the viewer's timeline): no client
publishing, no services, no parameters, no connection graph, so nothing a WebSocket client sends reaches a ROS
topic or a service; a client that advertises a channel is refused by the server. The node's only ROS publisher is
its /diagnostics. It listens on 127.0.0.1 unless `host` says otherwise.

Several arms (`robot_geometry` names a robot file of several, as the graph passes it): every arm's topics, hand
camera, truth and computed channels, each in its arm's namespace (/arm_rear/hand_camera/image_raw/compressed,
/arm_rear/live_view/hand_overlay; streams.Catalogue), and the crop scheduler's decisions.

Cost to the graph: a ROS topic is subscribed only while a viewer watches a channel that needs it, camera frames
and joint states best effort (a viewer never makes a publisher resend), a frame over the rate is dropped before it
is parsed, and a client that falls behind loses its oldest messages (`message_backlog`), never stalls anything.

    scripts/run.sh ros2_ws/install/spray_live_view/lib/spray_live_view/live_view \
        --ros-args --params-file src/spray_live_view/config/live_view.yaml
    scripts/run.sh python scripts/launch.py --set live_view=true     # in the graph
"""

from __future__ import annotations

import functools
import importlib
import sys
import threading
import time
from collections import deque

import foxglove
from foxglove import Channel, Schema
from foxglove.channels import ImageAnnotationsChannel
from foxglove.messages import (
    CircleAnnotation,
    Color,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    TextAnnotation,
    Timestamp,
)
from foxglove.websocket import Capability
from geometry_msgs.msg import Point, PointStamped, PolygonStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Bool
from visualization_msgs.msg import Marker, MarkerArray

from spray_bag.definitions import DefinitionCache
from spray_bag.errors import UnknownTypeError
from spray_core.config import ConfigError, to_values
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import ImageFormatError, image_to_array, parse_image_cdr, stamp_to_ns
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import MomentFeatures

from . import overlay, streams
from .config import LiveViewConfig
from .imaging import RateLimiter, encode_jpeg

NODE_NAME = "live_view"
POLL_PERIOD_S = 0.1  # steady: viewers' subscriptions -> ROS subscriptions, the time broadcast
STATUS_PERIOD_S = 2.0  # steady: the OK status on /diagnostics
MARKER_LIFETIME_S = 0.5  # a spray spot no longer reported fades instead of staying

# A viewer's readers: best effort, newest only (a reliable publisher serves them without resending to them);
# latched ones deeper than spray_core.ros.qos.LATCHED_QOS, as /tf_static has one sample per publisher.
VIEW_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED_VIEW_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=16,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
QOS_OF = {
    "view": VIEW_QOS,
    "reliable": qos.COMMAND_QOS,
    "latched": LATCHED_VIEW_QOS,
    "events": qos.EVENT_QOS,
    "tf": qos.TF_QOS,  # as tf2_ros listeners
}
LATCHED_KEEP = {topics.TF_STATIC: 16}  # latched samples re-sent to a new viewer (one per publisher); others: 1


def message_class(type_name: str):
    """The Python class of "pkg/msg/Type"; ImportError/AttributeError when the package is not installed."""
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


def _color(rgba) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def annotations_message(ov: overlay.Overlay) -> ImageAnnotations:
    """overlay.Overlay -> foxglove.ImageAnnotations."""
    ts = _stamp(ov.stamp_ns)
    kinds = {"strip": PointsAnnotationType.LineStrip, "segments": PointsAnnotationType.LineList}
    return ImageAnnotations(
        circles=[
            CircleAnnotation(
                timestamp=ts,
                position=Point2(x=c.center[0], y=c.center[1]),
                diameter=c.diameter,
                thickness=c.thickness,
                outline_color=_color(c.color),
                fill_color=Color(r=0.0, g=0.0, b=0.0, a=0.0),
            )
            for c in ov.circles
        ],
        points=[
            PointsAnnotation(
                timestamp=ts,
                type=kinds[line.kind],
                points=[Point2(x=x, y=y) for x, y in line.points],
                outline_color=_color(line.color),
                thickness=line.thickness,
            )
            for line in ov.lines
        ],
        texts=[
            TextAnnotation(
                timestamp=ts,
                position=Point2(x=t.position[0], y=t.position[1]),
                text=t.text,
                font_size=t.font_size,
                text_color=_color(t.color),
                background_color=_color(t.background),
            )
            for t in ov.texts
        ],
    )


def marker_array(shapes, stamp) -> MarkerArray:
    """overlay.spray_markers' shapes -> visualization_msgs/MarkerArray (each with a short lifetime)."""
    arr = MarkerArray()
    for shape in shapes:
        m = Marker(ns=shape.name, id=0, action=Marker.ADD)
        m.header.stamp, m.header.frame_id = stamp, shape.frame_id
        m.lifetime = Duration(seconds=MARKER_LIFETIME_S).to_msg()
        m.pose.orientation.w = 1.0
        m.color.r, m.color.g, m.color.b, m.color.a = shape.color
        if isinstance(shape, overlay.Sphere):
            m.type = Marker.SPHERE
            m.pose.position = Point(x=shape.position[0], y=shape.position[1], z=shape.position[2])
            m.scale.x = m.scale.y = m.scale.z = shape.diameter
        else:
            m.type = Marker.LINE_LIST
            m.scale.x = shape.width
            m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in (shape.start, shape.end)]
        arr.markers.append(m)
    return arr


class _Viewers:
    """foxglove ServerListener: which channels got a new viewer (called from the server's thread; read by
    the node's poll timer)."""

    def __init__(self):
        self.new = deque()
        self.lock = threading.Lock()

    def on_subscribe(self, client, channel) -> None:
        with self.lock:
            self.new.append(channel.id)

    def on_unsubscribe(self, client, channel) -> None:
        return None

    def take(self) -> set[int]:
        with self.lock:
            out = set(self.new)
            self.new.clear()
        return out


class _ArmView:
    """What the node keeps of one arm for its computed channels: its latest features, plan, nozzle and spray spot,
    and the stamps of its last hand frames sent."""

    def __init__(self, channels: streams.ArmChannels, hand_rate: float, marker_rate: float):
        self.channels = channels
        self.features: overlay.Features | None = None
        self.plan: overlay.Plan | None = None
        self.nozzle_point = None
        self.spot_point = None
        self.nozzle_open = False
        self.sent_hand_stamps: deque = deque(maxlen=8)  # stamps (ns) of the last hand frames sent
        self.overlay_limiter = RateLimiter(hand_rate)
        self.marker_limiter = RateLimiter(marker_rate)


class LiveViewNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "live view")
        self.config = declare_config(self, LiveViewConfig)
        self.p = Params(to_values(self.config))
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        try:
            arm_names = RobotGeometry.load(self.p.robot_geometry or None).arm_names
        except InvalidInputError as exc:
            raise ConfigError(f"robot_geometry: {exc}") from exc
        self.catalogue = streams.Catalogue.of(arm_names)
        self.fg_context = foxglove.Context()
        self.channels: dict[str, object] = {}
        self.types: dict[str, type] = {}
        self.missing: list[str] = []
        self._advertise()
        self.viewers = _Viewers()
        try:
            self.server = foxglove.start_server(
                name="spray live view",
                host=self.p.host,
                port=self.p.port,
                capabilities=[Capability.Time],  # read-only: no ClientPublish, Services, Parameters
                server_listener=self.viewers,
                context=self.fg_context,
                message_backlog_size=self.p.message_backlog,
            )
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types (address in use, bad host)
            raise ConfigError(f"live view cannot listen on {self.p.host}:{self.p.port}: {exc}") from exc
        self.subscriptions_by_topic: dict[str, object] = {}
        self.latched: dict[str, deque] = {
            f.topic: deque(maxlen=LATCHED_KEEP.get(f.topic, 1)) for f in self.catalogue.forwards if f.latched
        }
        rates = {"hand": self.p.hand_image_rate, "scene": self.p.scene_image_rate}
        self.limiters = {s.channel: RateLimiter(rates[s.camera]) for s in self.catalogue.images}  # each camera's own
        self.arms = [_ArmView(a, self.p.hand_image_rate, self.p.marker_rate) for a in self.catalogue.arms]
        self.arm_of_hand = {arm.channels.hand.source: arm for arm in self.arms}
        # the inputs of the computed channels: topic -> its handler (the message deserialized)
        self.handlers = {}
        for arm in self.arms:
            t, c = arm.channels.arm_topics, arm.channels
            self.handlers.update(
                {
                    t.FEATURES: functools.partial(self.on_features, arm),
                    t.IMAGE_WAYPOINTS: functools.partial(self.on_waypoints, arm),
                    c.truth("nozzle"): functools.partial(self.on_nozzle_point, arm),
                    c.truth("spray_spot"): functools.partial(self.on_spot, arm),
                    t.NOZZLE: functools.partial(self.on_nozzle, arm),
                }
            )
        self.jpeg_s = deque(maxlen=50)
        self.sent = {s.channel: 0 for s in self.catalogue.images}
        self.rejected = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(POLL_PERIOD_S, self.poll, clock=steady)
        self.create_timer(STATUS_PERIOD_S, self.report, clock=steady)
        self.get_logger().info(
            f"live view on ws://{self.p.host}:{self.server.port} (read-only; {len(self.channels)} channels"
            + (f" of the arms {', '.join(arm_names)}" if len(arm_names) > 1 else "")
            + (
                f"; not served, their message packages are not installed: {', '.join(self.missing)}"
                if self.missing
                else ""
            )
            + ")"
        )

    # ------------------------------------------------------------------------------------------------ setup
    def _advertise(self) -> None:
        defs = DefinitionCache()

        def ros_channel(topic: str, type_name: str):
            schema = Schema(name=type_name, encoding="ros2msg", data=defs.full_text(type_name).encode())
            return Channel(topic, schema=schema, message_encoding="cdr", context=self.fg_context)

        for f in self.catalogue.forwards:
            try:
                self.types[f.topic] = message_class(f.type_name)
                self.channels[f.topic] = ros_channel(f.topic, f.type_name)
            except (ImportError, AttributeError, UnknownTypeError):
                self.missing.append(f"{f.topic} ({f.type_name})")
        for s in self.catalogue.images:
            self.types[s.source] = message_class(self.catalogue.ros_type(s.source))
            self.channels[s.channel] = ros_channel(s.channel, "sensor_msgs/msg/CompressedImage")
        for d in self.catalogue.derived:
            if d.schema == "foxglove.ImageAnnotations":
                self.channels[d.channel] = ImageAnnotationsChannel(d.channel, context=self.fg_context)
            else:
                self.channels[d.channel] = ros_channel(d.channel, d.schema)

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _watched(self) -> set[str]:
        return {name for name, ch in self.channels.items() if self._has_viewers(ch)}

    @staticmethod
    def _has_viewers(channel) -> bool:
        base = getattr(channel, "base", channel)
        return bool(base.has_sinks())

    # ------------------------------------------------------------------------------------------------ timers
    def poll(self) -> None:
        """ROS subscriptions for the watched channels (only those), latched samples again for new viewers,
        and the clock for the viewer's timeline."""
        needed = {t for t in self.catalogue.ros_inputs(self._watched()) if t in self.types}
        for topic in needed - set(self.subscriptions_by_topic):
            self.subscriptions_by_topic[topic] = self._subscribe(topic)
        for topic in set(self.subscriptions_by_topic) - needed:
            self.destroy_subscription(self.subscriptions_by_topic.pop(topic))
        new = self.viewers.take()
        for topic, samples in self.latched.items():
            ch = self.channels.get(topic)
            if ch is not None and ch.id() in new:
                for data in samples:  # the DDS history went to the first viewer only
                    ch.log(data, log_time=self._now_ns())
        now = self._now_ns()
        if now > 0:
            self.server.broadcast_time(now)

    def report(self) -> None:
        jpeg_ms = 1e3 * sum(self.jpeg_s) / len(self.jpeg_s) if self.jpeg_s else 0.0
        self.diag.ok(
            "serving",
            url=f"ws://{self.p.host}:{self.server.port}",
            watched_channels=len(self._watched()),
            ros_subscriptions=len(self.subscriptions_by_topic),
            hand_images_sent=sum(self.sent[arm.channels.hand.channel] for arm in self.arms),
            scene_images_sent=self.sent[streams.SCENE.channel],
            jpeg_ms=jpeg_ms,
            rejected_inputs=self.rejected,
            not_served=", ".join(self.missing) or "-",
        )

    # ------------------------------------------------------------------------------------------------ inputs
    def _subscribe(self, topic: str):
        image = next((s for s in self.catalogue.images if s.source == topic), None)
        if image is not None:
            return self.create_subscription(
                self.types[topic], topic, lambda data: self.on_image(image, data), VIEW_QOS, raw=True
            )
        fwd = next(f for f in self.catalogue.forwards if f.topic == topic)
        return self.create_subscription(
            self.types[topic], topic, lambda data: self.on_raw(topic, data), QOS_OF[fwd.qos], raw=True
        )

    def on_raw(self, topic: str, data: bytes) -> None:
        ch = self.channels[topic]
        ch.log(data, log_time=self._now_ns())
        if topic in self.latched and data not in self.latched[topic]:
            self.latched[topic].append(data)
        handler = self.handlers.get(topic)
        if handler is not None:
            try:
                handler(deserialize_message(data, self.types[topic]))
            except Exception as exc:  # noqa: BLE001 - bytes that are no such message: reported, never fatal
                self._reject(f"{topic}: {exc}")

    def _reject(self, what: str) -> None:
        self.rejected += 1
        self.diag.error(f"input rejected: {what}", rejected=self.rejected)

    def on_image(self, stream: streams.ImageStream, data: bytes) -> None:
        ch = self.channels[stream.channel]
        if not self.limiters[stream.channel].ready(time.monotonic()):
            return
        t0 = time.perf_counter()
        try:
            raw = parse_image_cdr(data)
            jpeg = encode_jpeg(image_to_array(raw), self.p.jpeg_quality)
        except (ImageFormatError, InvalidInputError) as exc:
            self._reject(f"{stream.source}: {exc}")
            return
        msg = CompressedImage(header=raw.header, format="jpeg", data=jpeg)
        ch.log(serialize_message(msg), log_time=self._now_ns())
        self.jpeg_s.append(time.perf_counter() - t0)
        self.sent[stream.channel] += 1
        arm = self.arm_of_hand.get(stream.source)
        if arm is not None:
            arm.sent_hand_stamps.append(stamp_to_ns(raw.header.stamp))

    # Computed channels, per arm (self.handlers: which input feeds which).
    def on_features(self, arm: _ArmView, msg: MomentFeatures) -> None:
        f = overlay.Features(stamp_to_ns(msg.header.stamp), int(msg.status), msg.xg, msg.yg, msg.size, msg.orientation)
        arm.features = f
        log_time = self._now_ns()
        ch = self.channels[arm.channels.hand_overlay]
        if self._has_viewers(ch) and self._overlay_due(arm, f.stamp_ns):
            ch.log(annotations_message(overlay.hand_overlay(f, arm.plan, self.p.plan_max_age)), log_time=log_time)
        err = overlay.feature_error(f, arm.plan, self.p.plan_max_age)
        ch = self.channels[arm.channels.feature_error]
        if err is not None and self._has_viewers(ch):
            out = Vector3Stamped(header=msg.header)
            out.vector.x, out.vector.y, out.vector.z = err
            ch.log(serialize_message(out), log_time=log_time)

    def _overlay_due(self, arm: _ArmView, stamp_ns: int) -> bool:
        """An overlay goes with each hand frame sent (the features of that frame), or at the hand image rate while
        nobody watches the image itself; never at the full feature rate."""
        if self._has_viewers(self.channels[arm.channels.hand.channel]):
            return stamp_ns in arm.sent_hand_stamps
        return arm.overlay_limiter.ready(time.monotonic())

    def on_waypoints(self, arm: _ArmView, msg: PolygonStamped) -> None:
        arm.plan = overlay.Plan(stamp_to_ns(msg.header.stamp), tuple((p.x, p.y, p.z) for p in msg.polygon.points))

    def on_nozzle(self, arm: _ArmView, msg: Bool) -> None:
        arm.nozzle_open = bool(msg.data)

    def on_spot(self, arm: _ArmView, msg: PointStamped) -> None:
        arm.spot_point = (msg.header.frame_id, (msg.point.x, msg.point.y, msg.point.z))

    def on_nozzle_point(self, arm: _ArmView, msg: PointStamped) -> None:
        arm.nozzle_point = (msg.header.frame_id, (msg.point.x, msg.point.y, msg.point.z))
        ch = self.channels[arm.channels.spray_markers]
        if not self._has_viewers(ch) or not arm.marker_limiter.ready(time.monotonic()):
            return
        shapes = overlay.spray_markers(arm.nozzle_point, arm.spot_point, arm.nozzle_open)
        ch.log(serialize_message(marker_array(shapes, msg.header.stamp)), log_time=self._now_ns())
        arm.spot_point = None  # shown once: the simulator sends a spot only while there is one

    def on_shutdown(self) -> None:
        self.server.stop()


def main(args=None) -> int:
    return spin_node(LiveViewNode, args, config=LiveViewConfig)


if __name__ == "__main__":
    sys.exit(main())
