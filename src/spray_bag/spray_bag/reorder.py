"""The recorder's reorder window: messages in, in the order the executor took them; out, in log-time order
(no rclpy here).

Why: an executor takes one message per ready subscription per wait, so a busy recorder takes a 200 Hz topic's
backlog after the camera frames received later (seen: log times back by up to 15 s, chunks overlapping, a
time-ordered read needing 425 MB). Written in log-time order, chunks do not overlap and readers stream.

A message is held until no earlier one can arrive, at most `window_ns` of log time:
- `complete(t)`: every message with log time <= t has been pushed (the recorder knows it when its executor
  found every subscription empty at t), so everything up to t is released;
- the window: a message is released once a message `window_ns` newer has been pushed, and the oldest ones once
  more than `max_bytes` are held (so memory is bounded even when the executor is never idle);
- a message older than what was already released is late: it is released at once with its own log time (out of
  order, by at most the backlog), counted per topic (`late`), the worst lateness kept (`max_late_ns`).

    buf = ReorderBuffer(window_ns=2_000_000_000)
    out = buf.push("/joint_states", log_time_ns, item, size)   # -> [(log_time_ns, topic, item), ...] to write
    out += buf.complete(t_ns)
    out += buf.drain()                                         # at the end: the rest, in order
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter


class ReorderBuffer:
    def __init__(self, window_ns: int, max_bytes: int = 0):
        if window_ns < 0:
            raise ValueError(f"reorder window must be >= 0 ns, got {window_ns}")
        self.window_ns = int(window_ns)
        self.max_bytes = int(max_bytes)
        self._heap: list = []  # (log time, arrival, topic, item, size): arrival keeps equal times in order
        self._arrival = itertools.count()
        self.bytes = 0
        self.newest_ns: int | None = None  # newest log time pushed
        self.released_ns: int | None = None  # log time of the last message released (in order)
        self.late: Counter = Counter()
        self.max_late_ns = 0
        self.released = 0

    def __len__(self) -> int:
        return len(self._heap)

    def held_span_ns(self) -> int:
        """Log-time span of what is held (0 when empty)."""
        return self.newest_ns - self._heap[0][0] if self._heap and self.newest_ns is not None else 0

    def push(self, topic: str, log_time_ns: int, item, size: int = 0) -> list:
        """Hold a message; returns what can be written now, in order: [(log_time_ns, topic, item), ...]."""
        t = int(log_time_ns)
        if self.released_ns is not None and t < self.released_ns:
            self.late[topic] += 1
            self.max_late_ns = max(self.max_late_ns, self.released_ns - t)
            self.released += 1
            return [(t, topic, item)]
        heapq.heappush(self._heap, (t, next(self._arrival), topic, item, int(size)))
        self.bytes += int(size)
        self.newest_ns = t if self.newest_ns is None else max(self.newest_ns, t)
        out = self._release_until(self.newest_ns - self.window_ns)
        while self.max_bytes > 0 and self.bytes > self.max_bytes and self._heap:
            out.append(self._pop())
        return out

    def complete(self, t_ns: int) -> list:
        """Every message with log time <= t_ns has been pushed: release them, in order."""
        return self._release_until(int(t_ns))

    def drain(self) -> list:
        """Release everything held, in order (the end of the recording)."""
        out = []
        while self._heap:
            out.append(self._pop())
        return out

    def _release_until(self, t_ns: int) -> list:
        out = []
        while self._heap and self._heap[0][0] <= t_ns:
            out.append(self._pop())
        return out

    def _pop(self):
        t, _, topic, item, size = heapq.heappop(self._heap)
        self.bytes -= size
        self.released_ns = t if self.released_ns is None else max(self.released_ns, t)
        self.released += 1
        return (t, topic, item)
