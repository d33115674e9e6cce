"""The player's core, no rclpy: which of a bag's topics play (rosbag2's rules), reading ahead of the schedule in a
thread of its own (bounded memory), publishing each message at its instant, and the lateness of every message.

    source = ReadAhead(bag.messages(names, start_ns=first_ns), max_bytes=128 << 20)
    lateness = run_schedule(source, publish, first_ns, rate=1.0, stop=threading.Event())
    lateness.summary()  # {'count': ..., 'median_ms': ..., 'p99_ms': ..., 'max_ms': ..., 'over_5ms': ...}

The publish thread only takes ready messages off a queue, sleeps to their deadline and publishes: reading,
decompressing, CRC checks and any per-topic conversion (`TopicTransform`) run in the read-ahead thread.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from spray_bag.errors import BagError, UnknownTypeError
from spray_bag.metadata import TopicInfo
from spray_bag.reader import BagMessage

DEFAULT_READ_AHEAD_BYTES = 128 * 1024 * 1024
LATE_MS = 5.0  # the threshold the summary counts


@dataclass
class TopicTransform:
    """What a topic is published as: `type` (the publisher's type) and `convert(data) -> data` (CDR in, CDR out),
    applied ahead of the schedule in the read-ahead thread (e.g. decompressing images)."""

    type: str
    convert: Callable[[bytes], bytes]


def select_topics(
    topics: dict[str, TopicInfo],
    recorded_hashes: dict[str, set[str]],
    wanted: list[str] | None,
    installed_hash: Callable[[str], str],
) -> tuple[list[TopicInfo], list[str]]:
    """(the topics to play, a warning for each one skipped), by rosbag2's player rules: a topic whose type is not
    installed is skipped with a warning, and so is one whose recorded type hash (RIHS01) is not the installed
    type's (its bytes would be read as another type); a topic not serialized as cdr too. A topic the user named
    in `wanted` is refused instead (BagError), as is a selection that leaves nothing with messages to play.
    `installed_hash(type)` gives the installed type's hash ('' when unknown) or raises UnknownTypeError."""
    if wanted is not None:
        missing = [t for t in wanted if t not in topics]
        if missing:
            raise BagError(f"topics not in the bag: {', '.join(missing)} (bag has: {', '.join(sorted(topics))})")
    chosen, warnings = [], []
    for info in topics.values():
        if wanted is not None and info.name not in wanted:
            continue
        reason = _unplayable(info, recorded_hashes.get(info.name, set()), installed_hash)
        if reason is None:
            chosen.append(info)
        elif wanted is not None:
            raise BagError(f"topic {info.name}: {reason}")
        else:
            warnings.append(f"ignoring topic {info.name} ({info.message_count} messages): {reason}")
    if warnings and not any(t.message_count for t in chosen) and any(t.message_count for t in topics.values()):
        raise BagError("nothing to play: " + "; ".join(warnings))
    return chosen, warnings


def _unplayable(info: TopicInfo, recorded: set[str], installed_hash) -> str | None:
    if info.serialization_format != "cdr":
        return f"serialization format '{info.serialization_format}' is not cdr"
    try:
        installed = installed_hash(info.type)
    except UnknownTypeError as exc:
        return str(exc)
    stale = sorted(h for h in recorded if installed and h != installed)
    if stale:
        return (
            f"type hash mismatch: recorded {', '.join(stale)}, the installed {info.type} is {installed} "
            "(the message definition changed since the recording)"
        )
    return None


class ReadAhead:
    """A thread that takes messages from `messages` (converted by `transforms[topic]` where given) into a queue
    of at most `max_bytes` of data (and at least one message), ahead of whoever consumes them with get()."""

    def __init__(
        self,
        messages: Iterator[BagMessage],
        max_bytes: int = DEFAULT_READ_AHEAD_BYTES,
        transforms: dict[str, TopicTransform] | None = None,
        realtime_priority: int = 0,
    ):
        if max_bytes <= 0:
            raise BagError(f"read-ahead must be > 0 bytes, got {max_bytes}")
        self._messages = messages
        self._max_bytes = int(max_bytes)
        self._transforms = transforms or {}
        self._priority = int(realtime_priority)
        self._queue: collections.deque[BagMessage] = collections.deque()
        self._bytes = 0
        self._done = False
        self._closed = False
        self._error: BaseException | None = None
        self.waits = 0  # get() calls that found the queue empty: the reading fell behind the schedule
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="bag_read_ahead", daemon=True)
        self._thread.start()

    def _run(self):
        try:
            _set_priority(self._priority)
            for msg in self._messages:
                transform = self._transforms.get(msg.topic)
                if transform is not None:
                    data = transform.convert(msg.data)
                    msg = BagMessage(msg.topic, transform.type, data, msg.log_time_ns, msg.publish_time_ns)
                with self._cond:
                    while self._bytes >= self._max_bytes and self._queue and not self._closed:
                        self._cond.wait()
                    if self._closed:
                        return
                    self._queue.append(msg)
                    self._bytes += len(msg.data)
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the consumer: a corrupt chunk must stop the play, loudly
            self._error = exc
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def primed(self, timeout: float) -> None:
        """Wait until the queue is full or the bag read (at most `timeout` s): the first seconds then play
        from memory too."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._done and self._bytes < self._max_bytes and not self._closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._cond.wait(left)

    def get(self, timeout: float | None = None) -> BagMessage | None:
        """The next message; None at the end (or after `timeout` s without one: check `finished`). Raises what
        the reading thread raised."""
        with self._cond:
            if not self._queue and not self._done:
                self.waits += 1
                self._cond.wait_for(lambda: self._queue or self._done, timeout)
            if self._queue:
                msg = self._queue.popleft()
                self._bytes -= len(msg.data)
                self._cond.notify_all()
                return msg
            if self._error is not None:
                raise self._error
            return None

    @property
    def finished(self) -> bool:
        with self._cond:
            return self._done and not self._queue

    def close(self):
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(5.0)


def _set_priority(priority: int) -> None:
    """This thread at SCHED_FIFO `priority`, or at the normal policy for 0 (a thread inherits its creator's).
    Where the publisher runs at a real-time priority, the read-ahead runs just below it: it shares the GIL with
    the publisher, and a reader preempted by normal processes while holding the GIL holds the publisher too
    (seen: p99 178 ms late at SCHED_FIFO with the reader at normal priority, load 12 on 2 cores). Its CPU time is
    bounded by the read-ahead: it sleeps while the queue is full."""
    if not hasattr(os, "sched_setscheduler"):
        return
    try:
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        elif os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:  # not permitted: the publisher's own attempt reports it
        pass


class Lateness:
    """The lateness of each publish (the instant of its call minus its scheduled instant), in ns."""

    def __init__(self):
        self.values_ns = array("q")

    def add(self, late_s: float) -> None:
        self.values_ns.append(int(late_s * 1e9))

    def summary(self) -> dict:
        v = sorted(self.values_ns)
        if not v:
            return {"count": 0, "median_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0, f"over_{LATE_MS:g}ms": 0}
        return {
            "count": len(v),
            "median_ms": _percentile(v, 0.5) / 1e6,
            "p99_ms": _percentile(v, 0.99) / 1e6,
            "max_ms": v[-1] / 1e6,
            f"over_{LATE_MS:g}ms": sum(1 for x in v if x > LATE_MS * 1e6),
        }


def _percentile(sorted_values, q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default)."""
    pos = q * (len(sorted_values) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


def run_schedule(
    source: ReadAhead,
    publish: Callable[[BagMessage], None],
    first_ns: int,
    rate: float,
    stop: threading.Event,
    clock: Callable[[int], None] | None = None,
    clock_hz: float = 0.0,
    lateness: Lateness | None = None,
    prime_s: float = 2.0,
) -> Lateness:
    """Publish every message of `source` at t0 + (log time - first_ns) / rate, t0 the instant after the read-ahead
    was primed; `clock(bag_ns)` at `clock_hz` (bag time) in between. Returns the lateness of each publish."""
    if rate <= 0:
        raise BagError(f"rate must be > 0, got {rate}")
    lateness = lateness if lateness is not None else Lateness()
    source.primed(prime_s)
    period = 1.0 / clock_hz if clock is not None and clock_hz > 0 else None
    t0 = time.monotonic()
    next_clock = t0
    while not stop.is_set():
        msg = source.get(timeout=period)
        if msg is None:
            if source.finished:
                break
            due = None  # the reader is behind: keep the clock going meanwhile
        else:
            due = t0 + (msg.log_time_ns - first_ns) / 1e9 / rate
        while True:
            now = time.monotonic()
            if period is not None and now >= next_clock:
                clock(first_ns + int((now - t0) * rate * 1e9))
                while next_clock <= now:  # ticks missed while away are not made up in a burst
                    next_clock += period
                continue
            if due is None or now >= due or stop.is_set():
                break
            stop.wait(due - now if period is None else min(due, next_clock) - now)
        if msg is None or stop.is_set():
            continue
        lateness.add(now - due)
        publish(msg)
    return lateness
