"""The simulated nozzle valve with its own deadman (no ROS).

Open/close commands wait until their effective time (the same latency model as the joint commands); a command
with no effective time (realtime) acts on the next update. The valve closes by itself when no command took
effect for `timeout` (sim time) while it is open: a stalled or dead planner must not leave the nozzle spraying,
whatever the planner's own watchdog does. Time is integer nanoseconds.
"""

from spray_core.errors import InvalidInputError

DEFAULT_TIMEOUT = 0.1  # s of sim time: three hand frames without a nozzle command


class NozzleValve:
    def __init__(self, timeout: float = DEFAULT_TIMEOUT):
        if not timeout > 0:
            raise InvalidInputError(f"nozzle timeout must be > 0 s, got {timeout}")
        self.timeout_ns = int(round(timeout * 1e9))
        self.is_open = False
        self._queue: list[tuple[int, bool]] = []  # (effective ns, or -1 for "on the next update"; open)
        self._last_ns: int | None = None  # when the command in effect took effect
        self.deadman_closures = 0  # times the valve closed itself

    def command(self, open_: bool, effective_ns: int = -1) -> None:
        self._queue.append((int(effective_ns), bool(open_)))

    def update(self, t_ns: int) -> bool:
        """Apply the commands due at t_ns (in arrival order) and the deadman; return whether the valve is open."""
        keep = []
        for effective, open_ in self._queue:
            if effective <= t_ns:
                self.is_open = open_
                self._last_ns = t_ns if effective < 0 else effective
            else:
                keep.append((effective, open_))
        self._queue = keep
        if self.is_open and (self._last_ns is None or t_ns - self._last_ns > self.timeout_ns):
            self.is_open = False
            self.deadman_closures += 1
        return self.is_open
