"""`/diagnostics` reporting with log lines and rate limiting, shared by every node.

    diag = DiagnosticsReporter(node, "image input")
    diag.error("unsupported encoding 'yuv422'", topic="/hand_camera/image_raw")
    diag.ok("running", frames=123, latency_ms=4.2)

Each call publishes a `diagnostic_msgs/DiagnosticArray` with one `DiagnosticStatus` named
"<node name>: <component>" and logs warn/error with the node's logger. Throttling is per status, keyed by
(level, message): each key is published and logged at most once per `min_interval` seconds (steady clock, so it
also works while simulated time stands still), on its own clock, and its suppressed repeats are counted and sent
as the key "suppressed_repeats" with that same status's next publication (two errors that alternate at frame
rate are each published about once per interval, each with its own count). A message not published within the
interval (new, or changed text) goes out at once; so does a change of level from the last published status (the
way back from an error to OK, and into it again), at most once per interval per key as well, so /diagnostics
shows the current state while a flapping status is still bounded to two publications per key and interval.
Keys not reported for `forget_after` seconds are forgotten (at most `max_keys` are kept), so the memory stays
bounded whatever the messages hold.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from . import qos, topics

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


def format_value(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class _KeyState:
    """Throttling state of one (level, message): last publication, last level-change publication, repeats."""

    __slots__ = ("published", "forced", "suppressed", "seen")

    def __init__(self):
        self.published = -float("inf")
        self.forced = -float("inf")
        self.suppressed = 0
        self.seen = -float("inf")


class DiagnosticsReporter:
    def __init__(
        self,
        node,
        component_name: str,
        hardware_id: str = "",
        min_interval: float = 1.0,
        publisher=None,
        clock: Callable[[], float] = time.monotonic,
        forget_after: float = 60.0,
        max_keys: int = 256,
    ):
        """`publisher`: share one /diagnostics publisher between reporters of a node (default: own one);
        `clock`: steady seconds (injectable for tests)."""
        self._node = node
        self.component = component_name
        self.name = f"{node.get_name()}: {component_name}"
        self.hardware_id = hardware_id or node.get_fully_qualified_name()
        self.min_interval = float(min_interval)
        self._clock = clock
        self._publisher = publisher or node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.EVENT_QOS)
        self.forget_after = float(forget_after)
        self.max_keys = max(1, int(max_keys))
        self._keys: dict[tuple[int, str], _KeyState] = {}  # insertion order = least recently reported first
        self._shown_level: int | None = None  # level of the last published status
        self._last_sweep = -float("inf")
        self.suppressed_total = 0
        self.published_total = 0

    @property
    def publisher(self):
        return self._publisher

    def ok(self, message: str, **values) -> bool:
        return self.report(OK, message, **values)

    def warn(self, message: str, **values) -> bool:
        return self.report(WARN, message, **values)

    def error(self, message: str, **values) -> bool:
        return self.report(ERROR, message, **values)

    def stale(self, message: str, **values) -> bool:
        return self.report(STALE, message, **values)

    def report(self, level: int, message: str, **values) -> bool:
        """Publish and log a status unless its (level, message) was published within min_interval (see the
        module doc); True if published."""
        level_byte = bytes([level]) if isinstance(level, int) else level
        key = (level_byte[0], message)
        now = self._clock()
        self._forget(now)
        state = self._keys.pop(key, None) or _KeyState()
        self._keys[key] = state  # most recently reported last
        state.seen = now
        due = now - state.published >= self.min_interval
        level_change = (
            self._shown_level is not None and key[0] != self._shown_level and now - state.forced >= self.min_interval
        )
        if not (due or level_change):
            state.suppressed += 1
            self.suppressed_total += 1
            return False
        status = DiagnosticStatus()
        status.level = level_byte
        status.name = self.name
        status.message = message
        status.hardware_id = self.hardware_id
        status.values = [KeyValue(key=str(k), value=format_value(v)) for k, v in values.items()]
        if state.suppressed:
            status.values.append(KeyValue(key="suppressed_repeats", value=str(state.suppressed)))
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [status]
        self._publisher.publish(array)
        self.published_total += 1
        self._log(key[0], message, values, state.suppressed)
        state.published = now
        if not due:
            state.forced = now
        state.suppressed = 0
        self._shown_level = key[0]
        return True

    @property
    def tracked_keys(self) -> int:
        """How many (level, message) keys the reporter currently remembers (bounded)."""
        return len(self._keys)

    def _forget(self, now: float) -> None:
        """Drop keys not reported for forget_after s (checked at most once a second) and the least recently
        reported ones beyond max_keys."""
        if now - self._last_sweep >= 1.0:
            self._last_sweep = now
            for k in [k for k, st in self._keys.items() if now - st.seen > self.forget_after]:
                del self._keys[k]
        while len(self._keys) >= self.max_keys:
            del self._keys[next(iter(self._keys))]

    def _log(self, level: int, message: str, values: dict, suppressed: int) -> None:
        if level not in (WARN[0], ERROR[0]):
            return
        text = f"[{self.component}] {message}"
        if values:
            text += " (" + ", ".join(f"{k}={format_value(v)}" for k, v in values.items()) + ")"
        if suppressed:
            text += f" [{suppressed} repeats suppressed]"
        logger = self._node.get_logger()
        # Two call sites on purpose: rclpy remembers the severity of each logging call site and raises
        # "Logger severity cannot be changed between calls" if one line logs both warnings and errors.
        if level == WARN[0]:
            logger.warning(text)
        else:
            logger.error(text)
