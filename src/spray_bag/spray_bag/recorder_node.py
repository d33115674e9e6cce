"""The recorder: discovers topics by polling the graph, subscribes raw (no deserialization) with QoS adapted to
the publishers' offers as rosbag2 does, and hands (topic, bytes, receive time, source time) to a writer thread
through a queue, so compression and disk never block the subscription callbacks.

    rec = RecorderNode(RecorderOptions(output="out/bag", topics=["/joint_states"]), context=ctx)
    ... spin ...
    rec.stop()      # drains the queue, closes the bag (summary + metadata.yaml)
"""

from __future__ import annotations

import queue
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from rclpy.node import Node

from spray_bag import qos_yaml
from spray_bag.errors import BagError
from spray_bag.ros_qos import import_message_class, profile_from_rclpy, rclpy_from_profile
from spray_bag.writer import DEFAULT_CHUNK_SIZE, BagWriter


@dataclass
class RecorderOptions:
    output: str
    topics: list[str] = field(default_factory=list)
    all_topics: bool = False
    exclude: str = ""
    compression: str = "zstd"
    max_bag_size: int = 0
    max_bag_duration_s: float = 0.0
    chunk_size: int = DEFAULT_CHUNK_SIZE
    poll_period_s: float = 0.1
    include_hidden: bool = False
    # Subscription history depth (rosbag2 asks for 10). History does not affect QoS compatibility; a deep queue
    # keeps a 200 Hz topic from overflowing while the executor copies a 3.7 MB image.
    queue_depth: int = 1000


class _Sink:
    """Subscription callback with (message, info): queues the raw bytes with the receive and source times."""

    def __init__(self, recorder: RecorderNode, topic: str):
        self.recorder, self.topic = recorder, topic

    def __call__(self, data, info):
        rec = self.recorder
        rec.received[self.topic] += 1
        recv = info.get("received_timestamp") or time.time_ns()
        src = info.get("source_timestamp") or recv
        rec.queue.put((self.topic, data, int(recv), int(src)))


class RecorderNode(Node):
    def __init__(self, options: RecorderOptions, context=None, node_name: str = "spray_bag_recorder"):
        super().__init__(node_name, context=context)
        if not options.all_topics and not options.topics:
            raise BagError("nothing to record: give topics or --all")
        self.options = options
        self.exclude = re.compile(options.exclude) if options.exclude else None
        self.writer = BagWriter(options.output, compression=options.compression, chunk_size=options.chunk_size,
                                max_bag_size=options.max_bag_size,
                                max_bag_duration_ns=int(options.max_bag_duration_s * 1e9))
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.received: Counter = Counter()
        self.written: Counter = Counter()
        self.write_errors = 0
        self.subscriptions_by_topic: dict = {}
        self._refused: set[str] = set()
        self._stopped = False
        self._abandoned = False  # set by abandon(): the writer drops what is still queued
        self.dropped = 0  # messages received but dropped by abandon()
        self._thread = threading.Thread(target=self._write_loop, name="bag_writer", daemon=True)
        self._thread.start()
        self._discover()
        self.create_timer(options.poll_period_s, self._discover)
        what = "all topics" if options.all_topics else ", ".join(options.topics)
        self.get_logger().info(f"recording {what} to {options.output} ({options.compression})")

    def _wanted(self, name: str) -> bool:
        if name in self.subscriptions_by_topic or name in self._refused:
            return False
        if self.options.all_topics:
            if not self.options.include_hidden and any(p.startswith("_") for p in name.split("/") if p):
                return False
        elif name not in self.options.topics:
            return False
        return not (self.exclude and self.exclude.search(name))

    def _discover(self):
        if self._stopped:
            return
        for name, types in self.get_topic_names_and_types():
            if not self._wanted(name):
                continue
            infos = [i for i in self.get_publishers_info_by_topic(name) if i.node_name != self.get_name()]
            if not infos:
                continue  # no publisher yet: its offers decide the QoS, wait for one
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"{name} has several types {types}; recording {type_name}")
            try:
                cls = import_message_class(type_name)
                offers = [profile_from_rclpy(i.qos_profile) for i in infos]
                type_hash = str(infos[0].topic_type_hash)
                self.writer.definitions.full_text(type_name)  # fail here, in the node, if no definition
            except BagError as exc:
                self._refused.add(name)
                self.get_logger().error(f"not recording {name}: {exc}")
                continue
            request = rclpy_from_profile(qos_yaml.adapt_request_to_offers(offers))
            request.depth = max(1, int(self.options.queue_depth))
            self.queue.put(("__topic__", name, type_name, offers, type_hash))
            self.subscriptions_by_topic[name] = self.create_subscription(
                cls, name, _Sink(self, name), request, raw=True)
            self.get_logger().info(f"subscribed to {name} [{type_name}] "
                                   f"{qos_yaml.adapt_request_to_offers(offers)['reliability']}")

    def _write_loop(self):
        while True:
            item = self.queue.get()
            if item is None:
                return
            try:
                if item[0] == "__topic__":
                    _, name, type_name, offers, type_hash = item
                    self.writer.add_topic(name, type_name, offers, type_hash)
                elif self._abandoned:
                    self.dropped += 1
                else:
                    topic, data, recv, src = item
                    self.writer.write(topic, data, recv, src)
                    self.written[topic] += 1
            except (BagError, OSError) as exc:
                self.write_errors += 1
                if self.write_errors < 10:
                    self.get_logger().error(f"write failed: {exc}")

    @property
    def abandoned(self) -> bool:
        return self._abandoned

    @property
    def backlog(self) -> int:
        return self.queue.qsize()

    def abandon(self) -> None:
        """Drop the messages still queued for writing (a second stop request: the supervisor's SIGTERM after its
        SIGINT). The bag is then closed at once, valid, without them, instead of being cut by the SIGKILL that
        follows while a long backlog is written (seen: a 2 GB run bag left without its footer)."""
        if not self._abandoned:
            self._abandoned = True
            self.get_logger().warning(f"stop requested again: dropping the {self.queue.qsize()} queued messages "
                                      "and closing the bag now")

    def stop(self):
        """Stop subscribing, drain the queue (unless abandoned), close the bag. Idempotent; returns the bag
        metadata."""
        if not self._stopped:
            self._stopped = True
            for sub in list(self.subscriptions_by_topic.values()):
                self.destroy_subscription(sub)
            self.queue.put(None)
            self._thread.join()
            meta = self.writer.close()
            self.get_logger().info(
                f"closed {self.options.output}: {meta.message_count} messages in {len(meta.files)} file(s); "
                f"received {sum(self.received.values())}, written {sum(self.written.values())}"
                + (f", dropped {self.dropped} (stop requested twice)" if self.dropped else ""))
        return self.writer.metadata()
