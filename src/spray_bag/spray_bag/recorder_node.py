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
about `max_queue_s + reorder_window_s + flush_interval_s` before a crash.

Log-time order (spray_bag/reorder.py): the writer holds messages in a reorder window and writes them in log-time
(receive-time) order, so chunks do not overlap. The proof that no earlier message can come is the executor's:
`spin_once` (use it instead of executor.spin_once) notes when a wait found nothing ready, i.e. every message
received before then has been taken; without such a moment a message is held at most `reorder_window_s` (of log
time) or until `max_queue_bytes` are held. A message later than that is still written (with its own log time,
out of order), counted per topic and reported (/diagnostics WARN and at the end).

Images (`image_format` jpeg or png): every sensor_msgs/Image topic is recorded as image_transport's
`<topic>/compressed` (sensor_msgs/CompressedImage, spray_core/ros/compressed_image.py) instead of the raw topic:
the demo bag shrinks from 2.6 GB to about 0.25 GB with JPEG at quality 90. An image that cannot be encoded (an
encoding other than rgb8/bgr8/mono8, malformed) is not written: counted (`encode_errors`) and reported.

Progress (`progress_topic`, e.g. /recorder/progress): after writing a message of `progress_source` (the hand
camera's images) the writer publishes a sensor_msgs/TimeReference whose header.stamp is that message's stamp: "the
bag holds the run up to here". A lockstep simulator that takes it as an acknowledgement (its
`lockstep_wait_for_recorder`) paces the run to the writer, so a recording in lockstep loses nothing while the
queue, and what a crash can lose, stays at about a frame.
"""

from __future__ import annotations

import collections
import json
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from rclpy.executors import ShutdownException, TimeoutException
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import TimeReference

from spray_bag import qos_yaml
from spray_bag.errors import BagError
from spray_bag.reorder import ReorderBuffer
from spray_bag.ros_qos import import_message_class, profile_from_rclpy, rclpy_from_profile
from spray_bag.writer import DEFAULT_CHUNK_SIZE, BagWriter
from spray_core.errors import InvalidInputError
from spray_core.ros import qos
from spray_core.ros.compressed_image import CODECS, compress_image, compressed_topic, encode_params, raw_topic
from spray_core.ros.conversions import ImageFormatError, ns_to_stamp, parse_image_cdr
from spray_core.ros.diagnostics import DiagnosticsReporter

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_FORMATS = ("raw", *CODECS)
# A wait that found nothing ready at t proves every message received before t was taken; the margin covers the
# moment between DDS stamping a sample and making it visible to the wait set.
COMPLETE_MARGIN_NS = 2_000_000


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
    # log-time order: a message is held at most this long (log time) for earlier ones to arrive
    reorder_window_s: float = 2.0
    image_format: str = "raw"  # raw | jpeg | png: sensor_msgs/Image topics recorded as <topic>/compressed
    jpeg_quality: int = 90  # 1-100
    png_level: int = 3  # 0-9 (zlib level: higher is smaller and slower)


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
_COMPLETE = "__complete__"  # a queue item (_COMPLETE, t_ns): every message received up to t_ns is queued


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
        if options.image_format not in IMAGE_FORMATS:
            raise BagError(f"unknown image format '{options.image_format}' (choose from {', '.join(IMAGE_FORMATS)})")
        if options.reorder_window_s < 0:
            raise BagError(f"reorder window must be >= 0 s, got {options.reorder_window_s}")
        if options.image_format != "raw":
            try:
                encode_params(options.image_format, options.jpeg_quality, options.png_level)
            except InvalidInputError as exc:
                raise BagError(str(exc)) from exc
        self.writer = BagWriter(
            options.output,
            compression=options.compression,
            chunk_size=options.chunk_size,
            max_bag_size=options.max_bag_size,
            max_bag_duration_ns=int(options.max_bag_duration_s * 1e9),
        )
        self.queue = WriteQueue(options.max_queue_s, options.max_queue_bytes)
        self.reorder = ReorderBuffer(int(options.reorder_window_s * 1e9), options.max_queue_bytes)
        self.compressed: dict[str, str] = {}  # image topic -> the <topic>/compressed it is recorded as
        self.encode_errors: Counter = Counter()
        self._reported_late = 0
        self._reported_encode_errors = 0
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
        images = "raw" if options.image_format == "raw" else f"{options.image_format} <image>/compressed"
        self.get_logger().info(
            f"recording {what} to {options.output} ({options.compression}; images {images}; log-time order, "
            f"window {options.reorder_window_s:g} s)"
        )

    def _wanted(self, name: str) -> bool:
        if name in self.subscriptions_by_topic or name in self._refused:
            return False
        if self.options.all_topics:
            if not self.options.include_hidden and any(p.startswith("_") for p in name.split("/") if p):
                return False
        elif name not in self.options.topics:
            return False
        return not (self.exclude and self.exclude.search(name))

    def _record_as(self, name: str, type_name: str) -> tuple[str, str]:
        """The topic and type a discovered topic is written as: an image topic as its <topic>/compressed when
        images are compressed, unless that name is already recorded as a live topic of its own."""
        if self.options.image_format == "raw" or type_name != IMAGE_TYPE:
            return name, type_name
        out = compressed_topic(name)
        if out in self.subscriptions_by_topic:
            self.get_logger().warning(f"{out} is recorded from the graph already: recording {name} raw beside it")
            return name, type_name
        return out, COMPRESSED_TYPE

    def _shadowed(self, name: str, types, graph: dict) -> bool:
        """A live <image>/compressed whose image this recorder compresses itself (one channel per name)."""
        if self.options.image_format == "raw" or COMPRESSED_TYPE not in types or not name.endswith("/compressed"):
            return False
        image = raw_topic(name)
        return self.compressed.get(image) == name or (
            image not in self.subscriptions_by_topic and IMAGE_TYPE in graph.get(image, ())
        )

    def _type_hash(self, type_name: str) -> str:
        """RIHS01 hash of a type no publisher offers (the compressed images), from its installed .json."""
        try:
            path = self.writer.definitions.msg_file(type_name).with_suffix(".json")
            return str(json.loads(path.read_text(encoding="utf-8"))["type_hashes"][0]["hash_string"])
        except (BagError, OSError, ValueError, KeyError, IndexError):
            return ""

    def _discover(self):
        if self._stopped:
            return
        listing = self.get_topic_names_and_types()
        graph = {name: types for name, types in listing}
        for name, types in listing:
            if not self._wanted(name):
                continue
            if self._shadowed(name, types, graph):
                self._refused.add(name)
                self.get_logger().warning(f"not recording {name}: the recorder compresses {raw_topic(name)} itself")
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
            out_name, out_type = self._record_as(name, type_name)
            if out_name != name:
                self.compressed[name] = out_name
                type_hash = self._type_hash(out_type)
            self.queue.put(("__topic__", out_name, out_type, offers, type_hash))
            self.subscriptions_by_topic[name] = self.create_subscription(
                cls, name, _Sink(self, name), request, raw=True
            )
            self.get_logger().info(
                f"subscribed to {name} [{type_name}] {qos_yaml.adapt_request_to_offers(offers)['reliability']}"
                + (f", recorded as {out_name} [{out_type}]" if out_name != name else "")
            )

    def enqueue(self, topic: str, data, recv_ns: int, src_ns: int) -> bool:
        """Queue a message for the writer; False (dropped, counted) when the queue is at its byte bound."""
        return self.queue.offer((topic, data, recv_ns, src_ns), len(data))

    def spin_once(self, executor, timeout_sec: float) -> None:
        """executor.spin_once(timeout_sec), which also tells the writer when a wait found nothing ready: every
        message received before then has been taken, so the reorder window releases up to there (in lockstep
        that is right after each frame: the simulator waits for the progress of the frame held)."""
        try:
            try:
                handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0.0)
            except TimeoutException:
                # rclpy also raises this when it resumes after yielding an earlier wait's work: only a second,
                # fresh wait (the generator ended with the exception) that finds nothing proves the queues empty
                start = time.time_ns()
                handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except TimeoutException:
            self.queue.put((_COMPLETE, start - COMPLETE_MARGIN_NS))
            executor.spin_once(timeout_sec=timeout_sec)
            return
        except ShutdownException:
            return
        handler()
        if handler.exception() is not None:
            raise handler.exception()

    @property
    def late(self) -> Counter:
        """Per topic: messages that came after the reorder window had passed their log time (written anyway)."""
        return self.reorder.late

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
            "reorder_held": len(self.reorder),
            "reorder_held_s": self.reorder.held_span_ns() / 1e9,
            "late": sum(self.late.values()),
            "max_late_s": self.reorder.max_late_ns / 1e9,
            "encode_errors": sum(self.encode_errors.values()),
        }
        late, encode_errors = sum(self.late.values()), sum(self.encode_errors.values())
        if encode_errors > self._reported_encode_errors:
            worst = ", ".join(f"{t} {n}" for t, n in self.encode_errors.most_common(3))
            self.diag.error(
                f"images not recorded: they cannot be encoded as {self.options.image_format}: {worst}", **values
            )
        elif late > self._reported_late:
            worst = ", ".join(f"{t} {n}" for t, n in self.late.most_common(3))
            self.diag.warn(
                f"messages written out of log-time order: later than the reorder window "
                f"({self.options.reorder_window_s:g} s; worst {self.reorder.max_late_ns / 1e9:.3f} s): {worst}",
                **values,
            )
        elif dropped > self._reported_overflow:
            worst = ", ".join(f"{t} {n}" for t, n in self.overflow.most_common(3))
            self.diag.warn(
                f"dropping messages: the writer is behind (queue bound {self.options.max_queue_s:g} s, "
                f"{self.options.max_queue_bytes / 1e6:g} MB); dropped {worst}",
                **values,
            )
        else:
            self.diag.ok("recording", **values)
        self._reported_overflow = dropped
        self._reported_late, self._reported_encode_errors = late, encode_errors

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
                    self._write_failed("flush", exc)
                last_flush = time.monotonic()
            if item is None:  # nothing for a while: only the flush above
                continue
            if item is _END:
                self._write_all(self.reorder.drain())
                return
            try:
                self._handle(item)
            except (BagError, OSError) as exc:
                self._write_failed("write", exc)

    def _handle(self, item) -> None:
        if item[0] == "__topic__":
            _, name, type_name, offers, type_hash = item
            self.writer.add_topic(name, type_name, offers, type_hash)
        elif item[0] == _COMPLETE:
            self._write_all(self.reorder.complete(item[1]))
        elif self._abandoned:
            self.dropped += 1
        else:
            topic, data, recv, src = item
            out_topic = self.compressed.get(topic)
            if out_topic is not None:
                data = self._compress(topic, data)
                if data is None:
                    return
            self._write_all(self.reorder.push(topic, recv, (out_topic or topic, data, src), len(data)))

    def _compress(self, topic: str, data) -> bytes | None:
        """Serialized sensor_msgs/Image -> serialized CompressedImage; None (counted, logged) when it cannot."""
        try:
            msg = compress_image(
                parse_image_cdr(data), self.options.image_format, self.options.jpeg_quality, self.options.png_level
            )
        except ImageFormatError as exc:
            self.encode_errors[topic] += 1
            if sum(self.encode_errors.values()) <= 10:
                self.get_logger().error(f"image on {topic} not recorded: {exc}")
            return None
        return serialize_message(msg)

    def _write_all(self, released) -> None:
        """Write what the reorder window released, in its order; one failure does not lose the rest."""
        for recv, source, (topic, data, src) in released:
            if self._abandoned:
                self.dropped += 1
                continue
            try:
                self.writer.write(topic, data, recv, src)
            except (BagError, OSError) as exc:
                self._write_failed("write", exc)
                continue
            self.written[topic] += 1
            if self.progress_pub is not None and source == self.options.progress_source:
                self._progress(data)

    def _write_failed(self, what: str, exc: Exception) -> None:
        self.write_errors += 1
        if self.write_errors < 10:
            self.get_logger().error(f"{what} failed: {exc}")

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
                + (
                    f", {sum(self.late.values())} later than the reorder window (written out of order, worst "
                    f"{self.reorder.max_late_ns / 1e9:.3f} s): {dict(self.late)}"
                    if self.late
                    else ", in log-time order"
                )
                + (f", images not encodable: {dict(self.encode_errors)}" if self.encode_errors else "")
            )
        return self.writer.metadata()
