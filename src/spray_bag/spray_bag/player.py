"""The player: publishes a bag's serialized messages with their recorded timing, QoS from the recorded offers
(rosbag2's adapt_offer_to_recorded_offers), topic selection, remapping, rate, start offset, loop and /clock.

In a test or another tool, with a node of your own:

    player = BagPlayer(node, "out/run1", PlayOptions(topics=["/hand_camera/image_raw", "/joint_states"],
                                                     clock_hz=100.0, rate=1.0))
    player.wait_for_subscribers(timeout=5.0)   # optional: until each publisher is matched
    stats = player.play()                      # blocking; or player.start() / player.stop() / player.join()

Messages are published as the recorded bytes (Publisher.publish(bytes)): no deserialization. The timing core is
`spray_bag.playback` (no rclpy): a read-ahead thread reads the bag in log-time order, decompresses and converts
(`PlayOptions.transform`: a topic's published type and a bytes -> bytes conversion, e.g. decompressing images)
up to `read_ahead_bytes` ahead; the publishing thread only sleeps to each deadline and publishes, and with
`realtime_priority` it does so at SCHED_FIFO (the read-ahead thread one below: they share the GIL). `player.lateness`
holds the lateness of every publish. Topics that cannot be played (type not installed, recorded type hash not the
installed type's) are skipped with a warning, as rosbag2 does (`player.warnings`); named in `topics`, refused.
With `decompress_images`, an image_transport `<image>/compressed` topic (sensor_msgs/CompressedImage, png or jpeg)
is published as the raw sensor_msgs/Image on `<image>` instead (`decompress_message`, a transform), so a bag
recorded with compressed images still feeds nodes that subscribe to the raw image (its name also selects it in
`topics`).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from rclpy.duration import Duration
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage

from spray_bag import playback, qos_yaml
from spray_bag.definitions import DefinitionCache
from spray_bag.errors import BagError
from spray_bag.metadata import TopicInfo
from spray_bag.reader import Bag
from spray_bag.ros_qos import import_message_class, rclpy_from_profile
from spray_core.ros import qos as spray_qos
from spray_core.ros.compressed_image import compressed_topic, decompress_image, raw_topic
from spray_core.ros.conversions import ImageFormatError, ns_to_stamp

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"

# The GIL is handed over after this long at most: the read-ahead thread's pure-Python stretches (parsing a chunk
# of small messages) then cannot hold a publish past its deadline for CPython's default 5 ms.
SWITCH_INTERVAL_S = 0.0005


@dataclass
class PlayOptions:
    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float = 0.0  # > 0: publish /clock at this rate (bag time) while playing
    delay_s: float = 0.0
    read_ahead_bytes: int = playback.DEFAULT_READ_AHEAD_BYTES  # messages read and decoded ahead of the schedule
    # topic -> how it is published (type, conversion ahead of the schedule); None: as recorded
    transform: Callable[[TopicInfo], playback.TopicTransform | None] | None = None
    realtime_priority: int = 0  # > 0: the publishing thread runs SCHED_FIFO at this priority (where permitted)
    decompress_images: bool = False  # <image>/compressed (CompressedImage) published as Image on <image>


def parse_remaps(items) -> dict[str, str]:
    """['old:=new', ...] -> {'old': 'new'}."""
    out = {}
    for item in items or []:
        old, sep, new = item.partition(":=")
        if not sep or not old or not new:
            raise BagError(f"remap '{item}' is not of the form old:=new")
        out[old] = new
    return out


def installed_hash(definitions: DefinitionCache) -> Callable[[str], str]:
    """type -> the installed type's RIHS01 hash; UnknownTypeError when its Python class or its .msg is missing."""

    def check(type_name: str) -> str:
        import_message_class(type_name)
        return definitions.type_hash(type_name)

    return check


def decompress_message(data) -> bytes:
    """A serialized sensor_msgs/CompressedImage (png, jpeg) -> the serialized sensor_msgs/Image it holds.
    BagError when it cannot be decoded."""
    try:
        return serialize_message(decompress_image(deserialize_message(bytes(data), CompressedImage)))
    except ImageFormatError as exc:
        raise BagError(f"cannot decompress an image: {exc}") from exc


def _decompressed_topics(bag, wanted, enabled: bool) -> tuple[list | None, set]:
    """With decompression: the selection with each raw image name missing from the bag replaced by its
    <image>/compressed, and the set of compressed topics to decompress."""
    if not enabled:
        return wanted, set()
    compressed = {n for n, t in bag.topics.items() if t.type == COMPRESSED_IMAGE and n.endswith("/compressed")}
    if wanted is not None:
        wanted = [
            compressed_topic(w) if w not in bag.topics and compressed_topic(w) in compressed else w for w in wanted
        ]
        compressed &= set(wanted)
    return wanted, compressed


def plan_topics(bag: Bag, options: PlayOptions) -> tuple[list | None, set, list[TopicInfo], list[str]]:
    """What a player of `bag` with `options` plays: (the selection, the compressed topics it decompresses, the
    topics, a warning per topic skipped); BagError when the selection cannot be played (playback.select_topics)."""
    wanted, decompressed = _decompressed_topics(bag, options.topics, options.decompress_images)
    topics, warnings = playback.select_topics(
        bag.topics, bag.recorded_hashes, wanted, installed_hash(DefinitionCache())
    )
    return wanted, decompressed, topics, warnings


class BagPlayer:
    def __init__(self, node, bag_path, options: PlayOptions | None = None):
        self.node = node
        self.options = options or PlayOptions()
        if self.options.rate <= 0:
            raise BagError(f"rate must be > 0, got {self.options.rate}")
        self.bag = Bag(bag_path)
        try:
            wanted, self.decompressed, self.topics, self.warnings = plan_topics(self.bag, self.options)
        except BagError:
            self.bag.close()
            raise
        for warning in self.warnings:  # rosbag2 too plays on without such a topic
            node.get_logger().warning(warning)
        self.transforms: dict[str, playback.TopicTransform] = {}
        self.publishers = {}
        for t in self.topics:
            transform = self.options.transform(t) if self.options.transform is not None else None
            out_name = self.options.remap.get(t.name, t.name)
            if t.name in self.decompressed:  # decoded in the read-ahead thread, published as the raw image
                image = raw_topic(t.name)
                if image in self.bag.topics and (wanted is None or image in wanted):
                    self.bag.close()
                    raise BagError(f"{t.name} would be decompressed onto {image}, which the bag has too")
                transform = playback.TopicTransform("sensor_msgs/msg/Image", decompress_message)
                out_name = self.options.remap.get(image, image)
            if transform is not None:
                self.transforms[t.name] = transform
            cls = import_message_class(transform.type if transform is not None else t.type)
            profile = rclpy_from_profile(qos_yaml.adapt_offer_to_recorded(t.offered_qos_profiles))
            self.publishers[t.name] = node.create_publisher(cls, out_name, profile)
        self.clock_pub = None
        if self.options.clock_hz > 0:
            self.clock_pub = node.create_publisher(Clock, "/clock", spray_qos.CLOCK_QOS)
        self.published: Counter = Counter()
        self.lateness = playback.Lateness()  # of every publish, all passes
        self.priority_note = ""
        self._realtime = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: Exception | None = None

    def wait_for_subscribers(self, timeout: float = 5.0, topics=None) -> bool:
        """Wait until every (selected) publisher has at least one subscriber; False on timeout."""
        names = topics or list(self.publishers)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.publishers[n].get_subscription_count() > 0 for n in names):
                return True
            time.sleep(0.02)
        return False

    def _publish_clock(self, bag_ns: int):
        self.clock_pub.publish(Clock(clock=ns_to_stamp(int(bag_ns))))

    def _publish(self, msg):
        self.publishers[msg.topic].publish(msg.data)
        self.published[msg.topic] += 1

    def _raise_priority(self):
        """SCHED_FIFO for this (the publishing) thread; the read-ahead thread then runs one below it."""
        if self.options.realtime_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.options.realtime_priority))
            self._realtime = True
            self.priority_note = f"publishing at SCHED_FIFO priority {self.options.realtime_priority}"
        except (OSError, AttributeError) as exc:
            self.priority_note = f"SCHED_FIFO not permitted ({exc}): publishing at normal priority"
            self.node.get_logger().warning(self.priority_note)

    def play(self) -> Counter:
        """Play (blocking) until the end (or forever with loop, until stop()). Returns messages per topic."""
        opts = self.options
        start, _ = self.bag.time_range()
        if opts.delay_s > 0 and self._stop.wait(opts.delay_s):
            return self.published
        first_ns = start + int(opts.start_offset_s * 1e9)
        names = [t.name for t in self.topics]
        if sys.getswitchinterval() > SWITCH_INTERVAL_S:
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        previous = (os.sched_getscheduler(0), os.sched_getparam(0)) if self.options.realtime_priority > 0 else None
        self._raise_priority()
        clock = self._publish_clock if self.clock_pub is not None else None
        try:
            while not self._stop.is_set():
                source = playback.ReadAhead(
                    self.bag.messages(names, start_ns=first_ns),
                    opts.read_ahead_bytes,
                    self.transforms,
                    # just below the publisher (playback._set_priority says why), or normal
                    realtime_priority=max(1, opts.realtime_priority - 1) if self._realtime else 0,
                )
                try:
                    playback.run_schedule(
                        source, self._publish, first_ns, opts.rate, self._stop, clock, opts.clock_hz, self.lateness
                    )
                finally:
                    source.close()
                if not opts.loop:
                    break
        finally:
            if previous is not None and self._realtime:  # the caller's thread as it was (play() may run in it)
                os.sched_setscheduler(0, *previous)
                self._realtime = False
        return self.published

    def start(self) -> threading.Thread:
        def run():
            try:
                self.play()
            except Exception as exc:  # reported through .error, the thread must not die silently
                self.error = exc

        self._thread = threading.Thread(target=run, name="bag_player", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self):
        self._stop.set()

    def join(self, timeout=None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    @property
    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def close(self, ack_timeout: float = 2.0):
        """Stop, let the reliable subscribers acknowledge what was sent (up to `ack_timeout` s in all: the last
        messages of a bag are otherwise lost when the publishers go away right after them), then release."""
        self.stop()
        self.join(5.0)
        deadline = time.monotonic() + ack_timeout
        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))
        for pub in self.publishers.values():
            self.node.destroy_publisher(pub)
        if self.clock_pub is not None:
            self.node.destroy_publisher(self.clock_pub)
        self.bag.close()
