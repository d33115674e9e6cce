"""The recorder: discovers topics by polling the graph, subscribes raw (no deserialization) with QoS adapted to
the publishers' offers as rosbag2 does, and hands (topic, bytes, receive time, source time) to a writer thread
through a queue, so compression and disk never block the subscription callbacks.

    rec = RecorderNode(RecorderOptions(output="out/bag", topics=["/joint_states"]), context=ctx)
    ... spin ...
    rec.stop()      # drains the queue, closes the bag (summary + metadata.yaml)

What a crash (kill -9) can lose is bounded to about a second (issue 14.9: 7 s, ~400 MB, were lost when the
writer ran behind): the queue holds at most `max_queue_s` seconds (the age of its oldest message) and
`max_queue_bytes` bytes; a message that would exceed either is dropped, counted per topic and reported on
/diagnostics (WARN) and at the end, so the bag says it has a gap rather than the memory growing without end; and
the writer closes the chunk in progress at least every `flush_interval_s` seconds, even when it is not full, so
what was written reaches the file (unbuffered: the OS has it) and `spray_bag recover` gets everything up to
about `max_queue_s + flush_interval_s` before a crash.

Progress (`progress_topic`, e.g. /recorder/progress): after writing a message of `progress_source` (the hand
camera's images) the writer publishes a sensor_msgs/TimeReference whose header.stamp is that message's stamp: "the
bag holds the run up to here". A lockstep simulator that takes it as an acknowledgement (its
`lockstep_wait_for_recorder`) paces the run to the writer, so a recording in lockstep loses nothing while the
queue, and what a crash can lose, stays at about a frame.
"""

from __future__ import annotations

import collections
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from rclpy.node import Node
from sensor_msgs.msg import TimeReference

from spray_bag import qos_yaml
from spray_bag.errors import BagError
from spray_bag.ros_qos import import_message_class, profile_from_rclpy, rclpy_from_profile
from spray_bag.writer import DEFAULT_CHUNK_SIZE, BagWriter
from spray_core.ros import qos
from spray_core.ros.conversions import ns_to_stamp
from spray_core.ros.diagnostics import DiagnosticsReporter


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
    # The writer's queue: at most this old (s, its oldest message) and this big (bytes); beyond, new messages
    # are dropped and counted (what a crash can lose is bounded by it).
    max_queue_s: float = 1.0
    max_queue_bytes: int = 256 * 1024 * 1024
    flush_interval_s: float = 0.5  # the chunk in progress is closed (written) at least this often
    status_period_s: float = 1.0  # /diagnostics: queue, drops, written
    progress_topic: str = ""  # sensor_msgs/TimeReference after each progress_source message written ("": none)
    progress_source: str = "/hand_camera/image_raw"


class WriteQueue:
    """The writer thread's FIFO, bounded in seconds and bytes for messages (control items always go in).

    Every message is handed to the writer within `max_s` of its arrival or dropped: messages that waited longer
    are dropped from the head (by `get` and by `offer`, so a stuck writer does not hold more either), and a new
    message is refused when it would take the queue past `max_bytes`. `dropped` counts both, per topic (a
    message item is (topic, data, ...)). put(item): unconditional (topic declarations, the end marker);
    offer(item, size) -> False when refused; get(timeout) -> the next item, or None on timeout."""

    def __init__(self, max_s: float = float("inf"), max_bytes: int = 0, clock=time.monotonic):
        self.max_s = float(max_s)
        self.max_bytes = int(max_bytes)
        self._clock = clock
        self._items: collections.deque = collections.deque()  # (item, size, enqueued at, is a message)
        self._cond = threading.Condition()
        self.bytes = 0
        self.dropped: Counter = Counter()

    def put(self, item, size: int = 0) -> None:
        with self._cond:
            self._append(item, size, self._clock(), False)

    def offer(self, item, size: int) -> bool:
        with self._cond:
            now = self._clock()
            self._expire(now)
            if self.max_bytes > 0 and self.bytes + size > self.max_bytes and self._items:
                self.dropped[item[0]] += 1
                return False
            self._append(item, size, now, True)
            return True

    def _append(self, item, size: int, now: float, message: bool) -> None:
        self._items.append((item, size, now, message))
        self.bytes += size
        self._cond.notify()

    def _expire(self, now: float) -> None:
        while self._items and self._items[0][3] and now - self._items[0][2] > self.max_s:
            item, size, _, _ = self._items.popleft()
            self.bytes -= size
            self.dropped[item[0]] += 1

    def get(self, timeout: float | None = None):
        with self._cond:
            self._expire(self._clock())
            if not self._items and not self._cond.wait_for(lambda: self._items, timeout):
                return None
            self._expire(self._clock())
            if not self._items:
                return None
            item, size, _, _ = self._items.popleft()
            self.bytes -= size
            return item

    def age(self) -> float:
        """Seconds the oldest queued item has waited (0 when empty)."""
        with self._cond:
            return self._clock() - self._items[0][2] if self._items else 0.0

    def qsize(self) -> int:
        return len(self._items)


_END = object()  # the writer's end marker


class _Sink:
    """Subscription callback with (message, info): queues the raw bytes with the receive and source times."""

    def __init__(self, recorder: RecorderNode, topic: str):
        self.recorder, self.topic = recorder, topic

    def __call__(self, data, info):
        rec = self.recorder
        rec.received[self.topic] += 1
        recv = info.get("received_timestamp") or time.time_ns()
        src = info.get("source_timestamp") or recv
        rec.enqueue(self.topic, data, int(recv), int(src))


class RecorderNode(Node):
    def __init__(self, options: RecorderOptions, context=None, node_name: str = "spray_bag_recorder"):
        super().__init__(node_name, context=context)
        if not options.all_topics and not options.topics:
            raise BagError("nothing to record: give topics or --all")
        self.options = options
        self.exclude = re.compile(options.exclude) if options.exclude else None
        self.writer = BagWriter(
            options.output,
            compression=options.compression,
            chunk_size=options.chunk_size,
            max_bag_size=options.max_bag_size,
            max_bag_duration_ns=int(options.max_bag_duration_s * 1e9),
        )
        self.queue = WriteQueue(options.max_queue_s, options.max_queue_bytes)
        self.received: Counter = Counter()
        self.written: Counter = Counter()
        self.write_errors = 0
        self.subscriptions_by_topic: dict = {}
        self._refused: set[str] = set()
        self._stopped = False
        self._abandoned = False  # set by abandon(): the writer drops what is still queued
        self.dropped = 0  # messages received but dropped by abandon()
        self.flushes = 0
        self.diag = DiagnosticsReporter(self, "recorder")
        self.progress_pub = (
            self.create_publisher(TimeReference, options.progress_topic, qos.COMMAND_QOS)
            if options.progress_topic
            else None
        )
        self._reported_overflow = 0
        self._last_activity: tuple = ()
        self._last_status = -float("inf")
        self._thread = threading.Thread(target=self._write_loop, name="bag_writer", daemon=True)
        self._thread.start()
        self._discover()
        self.create_timer(options.poll_period_s, self._discover)
        self.create_timer(options.status_period_s, self.report_status)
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
                cls, name, _Sink(self, name), request, raw=True
            )
            self.get_logger().info(
                f"subscribed to {name} [{type_name}] {qos_yaml.adapt_request_to_offers(offers)['reliability']}"
            )

    def enqueue(self, topic: str, data, recv_ns: int, src_ns: int) -> bool:
        """Queue a message for the writer; False (dropped, counted) when the queue is at its byte bound."""
        return self.queue.offer((topic, data, recv_ns, src_ns), len(data))

    @property
    def overflow(self) -> Counter:
        """Per topic: messages dropped because the writer was behind (the queue's bounds)."""
        return self.queue.dropped

    @property
    def overflow_dropped(self) -> int:
        return sum(self.queue.dropped.values())

    def report_status(self, heartbeat_s: float = 10.0) -> None:
        """/diagnostics: OK while nothing was dropped, WARN (and a log line) when the queue bound dropped
        messages since the last report. While nothing comes in, only every `heartbeat_s` (the recorder records
        /diagnostics too: an idle graph's bag then stays idle)."""
        dropped = self.overflow_dropped
        activity = (sum(self.received.values()), dropped, self.queue.qsize())
        now = time.monotonic()
        if activity == self._last_activity and now - self._last_status < heartbeat_s:
            return
        self._last_activity, self._last_status = activity, now
        values = {
            "queued": self.queue.qsize(),
            "queued_mb": self.queue.bytes / 1e6,
            "backlog_s": self.queue.age(),
            "received": sum(self.received.values()),
            "written": sum(self.written.values()),
            "dropped_queue_full": dropped,
            "write_errors": self.write_errors,
            "chunk_flushes": self.flushes,
        }
        if dropped > self._reported_overflow:
            worst = ", ".join(f"{t} {n}" for t, n in self.overflow.most_common(3))
            self.diag.warn(
                f"dropping messages: the writer is behind (queue bound {self.options.max_queue_s:g} s, "
                f"{self.options.max_queue_bytes / 1e6:g} MB); dropped {worst}",
                **values,
            )
        else:
            self.diag.ok("recording", **values)
        self._reported_overflow = dropped

    def _flush_due(self, last: float) -> bool:
        return time.monotonic() - last >= self.options.flush_interval_s

    def _write_loop(self):
        last_flush = time.monotonic()
        while True:
            item = self.queue.get(timeout=self.options.flush_interval_s / 2)
            if self._flush_due(last_flush):  # the chunk in progress to the file, full or not
                try:
                    self.writer.flush()
                    self.flushes += 1
                except (BagError, OSError) as exc:
                    self.write_errors += 1
                    if self.write_errors < 10:
                        self.get_logger().error(f"flush failed: {exc}")
                last_flush = time.monotonic()
            if item is None:  # nothing for a while: only the flush above
                continue
            if item is _END:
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
                    if self.progress_pub is not None and topic == self.options.progress_source:
                        self._progress(data)
            except (BagError, OSError) as exc:
                self.write_errors += 1
                if self.write_errors < 10:
                    self.get_logger().error(f"write failed: {exc}")

    def _progress(self, data) -> None:
        """The bag holds the run up to this message's stamp (its CDR header's, read without deserializing)."""
        import struct

        raw = bytes(data[:12])
        if len(raw) < 12:
            return
        sec, nsec = struct.unpack_from("<iI" if raw[1] & 0x01 else ">iI", raw, 4)
        msg = TimeReference(source=self.options.progress_source)
        msg.header.stamp = ns_to_stamp(int(sec) * 1_000_000_000 + int(nsec))
        msg.time_ref = msg.header.stamp
        try:
            self.progress_pub.publish(msg)
        except Exception as exc:  # noqa: BLE001 - the context went away at the end: the bag matters, not this
            if self.context.ok():
                self.get_logger().error(f"progress not published: {exc}")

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
            self.get_logger().warning(
                f"stop requested again: dropping the {self.queue.qsize()} queued messages and closing the bag now"
            )

    def stop(self):
        """Stop subscribing, drain the queue (unless abandoned), close the bag. Idempotent; returns the bag
        metadata."""
        if not self._stopped:
            self._stopped = True
            for sub in list(self.subscriptions_by_topic.values()):
                self.destroy_subscription(sub)
            self.queue.put(_END)
            self._thread.join()
            meta = self.writer.close()
            over = self.overflow_dropped
            self.get_logger().info(
                f"closed {self.options.output}: {meta.message_count} messages in {len(meta.files)} file(s); "
                f"received {sum(self.received.values())}, written {sum(self.written.values())}"
                + (f", dropped {self.dropped} (stop requested twice)" if self.dropped else "")
                + (f", dropped {over} while the writer was behind (queue bound): {dict(self.overflow)}" if over else "")
            )
        return self.writer.metadata()
