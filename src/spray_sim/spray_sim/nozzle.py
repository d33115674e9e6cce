"""The simulated nozzle valve with its own deadman (no ROS).

Open/close commands wait until their effective time (the same latency model as the joint commands); a command
with no effective time (realtime) acts on the next update. The valve closes by itself when no command took
effect for `timeout` (sim time) while it is open: a stalled or dead planner must not leave the nozzle spraying,
whatever the planner's own watchdog does. Time is integer nanoseconds.

Every change of the valve is kept as (time, open, why, last command) in `changes` (why: "command", "deadman",
"halt"; last command: when the last command before the change took effect, or None), for the audit: a closing
measured from the last command that kept the valve open.
"""

from spray_core.errors import InvalidInputError

DEFAULT_TIMEOUT = 0.05  # s of sim time: a frame and a half without a nozzle command


class NozzleValve:
    def __init__(self, timeout: float = DEFAULT_TIMEOUT):
        if not timeout > 0:
            raise InvalidInputError(f"nozzle timeout must be > 0 s, got {timeout}")
        self.timeout_ns = int(round(timeout * 1e9))
        self.is_open = False
        self._queue: list[tuple[int, bool]] = []  # (effective ns, or -1 for "on the next update"; open)
        self._last_ns: int | None = None  # when the command in effect took effect
        self.deadman_closures = 0  # times the valve closed itself
        self.changes: list[tuple[int, bool, str, int | None]] = []  # (t_ns, open, why, last command ns), bounded

    def command(self, open_: bool, effective_ns: int = -1) -> None:
        self._queue.append((int(effective_ns), bool(open_)))

    def close_now(self, t_ns: int) -> None:
        """Close at once and drop the queued commands (the controller is gone)."""
        self._queue.clear()
        if self.is_open:
            self.is_open = False
            self._change(t_ns, "halt")

    def _change(self, t_ns: int, why: str) -> None:
        self.changes.append((int(t_ns), self.is_open, why, self._last_ns))
        if len(self.changes) > 10000:
            del self.changes[:5000]

    def update(self, t_ns: int) -> bool:
        """Apply the commands due at t_ns (in arrival order) and the deadman; return whether the valve is open."""
        keep = []
        for effective, open_ in self._queue:
            if effective <= t_ns:
                when = t_ns if effective < 0 else effective
                if open_ != self.is_open:
                    self.is_open = open_
                    self._change(when, "command")
                self._last_ns = when
            else:
                keep.append((effective, open_))
        self._queue = keep
        if self.is_open and (self._last_ns is None or t_ns - self._last_ns > self.timeout_ns):
            self.is_open = False
            self.deadman_closures += 1
            # the valve's own timer closes it at the deadline (updates come at the simulator's events)
            self._change(t_ns if self._last_ns is None else self._last_ns + self.timeout_ns, "deadman")
        return self.is_open
