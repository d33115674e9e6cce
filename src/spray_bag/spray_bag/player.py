"""The player: publishes a bag's serialized messages with their recorded timing, QoS from the recorded offers
(rosbag2's adapt_offer_to_recorded_offers), topic selection, remapping, rate, start offset, loop and /clock.

In a test or another tool, with a node of your own:

    player = BagPlayer(node, "out/run1", PlayOptions(topics=["/hand_camera/image_raw", "/joint_states"],
                                                     clock_hz=100.0, rate=1.0))
    player.wait_for_subscribers(timeout=5.0)   # optional: until each publisher is matched
    stats = player.play()                      # blocking; or player.start() / player.stop() / player.join()

Messages are published as the recorded bytes (Publisher.publish(bytes)): no deserialization; with
`decompress_images`, an image_transport `<image>/compressed` topic (sensor_msgs/CompressedImage, png or jpeg) is
published as the raw sensor_msgs/Image on `<image>` instead (`decompress_message`), so a bag recorded with
compressed images still feeds nodes that subscribe to the raw image (its name also selects it in `topics`).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from rclpy.duration import Duration
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage

from spray_bag import qos_yaml
from spray_bag.errors import BagError
from spray_bag.reader import Bag
from spray_bag.ros_qos import import_message_class, rclpy_from_profile
from spray_core.ros import qos as spray_qos
from spray_core.ros.compressed_image import compressed_topic, decompress_image, raw_topic
from spray_core.ros.conversions import ImageFormatError, ns_to_stamp

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"


@dataclass
class PlayOptions:
    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float = 0.0  # > 0: publish /clock at this rate (bag time) while playing
    delay_s: float = 0.0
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


class BagPlayer:
    def __init__(self, node, bag_path, options: PlayOptions | None = None):
        self.node = node
        self.options = options or PlayOptions()
        if self.options.rate <= 0:
            raise BagError(f"rate must be > 0, got {self.options.rate}")
        self.bag = Bag(bag_path)
        wanted, self.decompressed = _decompressed_topics(self.bag, self.options.topics, self.options.decompress_images)
        if wanted is not None:
            missing = [t for t in wanted if t not in self.bag.topics]
            if missing:
                raise BagError(
                    f"topics not in the bag: {', '.join(missing)} (bag has: {', '.join(sorted(self.bag.topics))})"
                )
        self.topics = [t for t in self.bag.topics.values() if wanted is None or t.name in wanted]
        self.publishers = {}
        for t in self.topics:
            if t.serialization_format != "cdr":
                raise BagError(f"topic {t.name}: serialization format '{t.serialization_format}' is not cdr")
            cls = import_message_class(t.type)
            profile = rclpy_from_profile(qos_yaml.adapt_offer_to_recorded(t.offered_qos_profiles))
            out_name = self.options.remap.get(t.name, t.name)
            if t.name in self.decompressed:
                image = raw_topic(t.name)
                if image in self.bag.topics and (wanted is None or image in wanted):
                    raise BagError(f"{t.name} would be decompressed onto {image}, which the bag has too")
                cls, out_name = import_message_class("sensor_msgs/msg/Image"), self.options.remap.get(image, image)
            self.publishers[t.name] = node.create_publisher(cls, out_name, profile)
        self.clock_pub = None
        if self.options.clock_hz > 0:
            self.clock_pub = node.create_publisher(Clock, "/clock", spray_qos.CLOCK_QOS)
        self.published: Counter = Counter()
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
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=ns_to_stamp(int(bag_ns))))

    def play(self) -> Counter:
        """Play (blocking) until the end (or forever with loop, until stop()). Returns messages per topic."""
        opts = self.options
        start, _ = self.bag.time_range()
        if opts.delay_s > 0 and self._stop.wait(opts.delay_s):
            return self.published
        first_ns = start + int(opts.start_offset_s * 1e9)
        clock_period = 1.0 / opts.clock_hz if opts.clock_hz > 0 else None
        names = [t.name for t in self.topics]
        while not self._stop.is_set():
            t0 = time.monotonic()
            next_clock = t0
            for msg in self.bag.messages(names, start_ns=first_ns):
                due = t0 + (msg.log_time_ns - first_ns) / 1e9 / opts.rate
                while True:
                    now = time.monotonic()
                    if clock_period is not None and now >= next_clock:
                        self._publish_clock(first_ns + (now - t0) * opts.rate * 1e9)
                        next_clock += clock_period
                    if now >= due or self._stop.is_set():
                        break
                    wake = due if clock_period is None else min(due, next_clock)
                    self._stop.wait(max(0.0, wake - now))
                if self._stop.is_set():
                    break
                data = decompress_message(msg.data) if msg.topic in self.decompressed else msg.data
                self.publishers[msg.topic].publish(data)
                self.published[msg.topic] += 1
            if not opts.loop:
                break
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
