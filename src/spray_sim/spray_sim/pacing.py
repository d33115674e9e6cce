"""Realtime pacing of the simulation against the wall clock (no ROS).

In realtime the simulated world does not wait for the graph, nor for the simulator's own process: each time the
simulator runs, it advances the physics to the wall clock's present, integrating the whole interval it was away,
so sim time never drifts behind. What the simulator could not produce in time is dropped, as a real camera
drops frames: a camera frame (or a joint state sample) whose successor on the same stream is already due when the
simulator gets to it is never rendered or sent. Ground truth is cheap and kept (the evaluation needs every
sample). Commands act when they arrive: the physics integrates each at its arrival time.

`RealtimePacer.select` makes that decision per event and keeps the counts; a *stall* is an episode in which the
simulator ran more than `stall_threshold` behind the wall clock (its process was descheduled or stopped, or it
could not render fast enough); each is reported once it is over, with its length and the frames it cost.

    pacer = RealtimePacer(stall_threshold_ns=33_000_000)
    kept, dropped = pacer.select(t_event_ns, events, now_ns, next_times)
    for stall in pacer.pop_finished_stalls(): report(stall)

The next hand frame is rendered (and serialized) just before its instant, `RenderLead.lead_ns` ahead, so that at
its instant only the sending is left; `next_action` says what the loop does next: render that frame ahead, sleep,
or advance the physics to the event that is due.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

# Streams whose stale samples are dropped (their successor due): the cameras and the joint encoders.
DROPPABLE = ("hand", "scene", "joint_state")


@dataclass(frozen=True)
class Stall:
    start_ns: int  # sim time of the first event processed late
    behind_ns: int  # the longest the simulator was behind the wall clock in it
    hand_dropped: int  # hand frames dropped during it
    scene_dropped: int


@dataclass
class PacingStats:
    dropped: dict = field(default_factory=lambda: dict.fromkeys(DROPPABLE, 0))
    stalls: int = 0
    longest_stall_ns: int = 0
    max_behind_ns: int = 0  # the most the simulator was behind the wall clock at an event


class RealtimePacer:
    def __init__(self, stall_threshold_ns: int):
        if stall_threshold_ns <= 0:
            raise ValueError(f"stall threshold must be > 0 ns, got {stall_threshold_ns}")
        self.stall_threshold_ns = int(stall_threshold_ns)
        self.stats = PacingStats()
        self._stall: dict | None = None  # the stall in progress
        self._finished: list[Stall] = []

    def select(self, t_ns: int, events, now_ns: int, next_times: dict) -> tuple[list[str], list[str]]:
        """(events to produce, events dropped) for the events due at sim time t_ns when the wall clock says
        now_ns (same origin); `next_times`: the next time of each stream after these events."""
        behind = max(0, int(now_ns) - int(t_ns))
        self.stats.max_behind_ns = max(self.stats.max_behind_ns, behind)
        kept, dropped = [], []
        for e in events:
            if e in DROPPABLE and next_times.get(e, now_ns + 1) <= now_ns:
                dropped.append(e)
                self.stats.dropped[e] += 1
            else:
                kept.append(e)
        self._track_stall(t_ns, behind, dropped)
        return kept, dropped

    def _track_stall(self, t_ns: int, behind: int, dropped: list) -> None:
        if behind > self.stall_threshold_ns:
            if self._stall is None:
                self._stall = {"start": int(t_ns), "behind": 0, "hand": 0, "scene": 0}
            s = self._stall
            s["behind"] = max(s["behind"], behind)
            s["hand"] += dropped.count("hand")
            s["scene"] += dropped.count("scene")
        elif self._stall is not None and behind <= self.stall_threshold_ns // 2:
            s, self._stall = self._stall, None
            self.stats.stalls += 1
            self.stats.longest_stall_ns = max(self.stats.longest_stall_ns, s["behind"])
            self._finished.append(Stall(s["start"], s["behind"], s["hand"], s["scene"]))

    @property
    def stalled(self) -> bool:
        return self._stall is not None

    def pop_finished_stalls(self) -> list[Stall]:
        out, self._finished = self._finished, []
        return out


class RenderLead:
    """How long before its instant the next hand frame is rendered: as long as 9 in 10 of the recent renders
    took, and 1 ms, within [2, 15] ms (8 ms until 5 renders are known), so that it leaves at its stamp (the render
    and the message's conversion were most of its age)."""

    def __init__(self):
        self.lead_ns = 8_000_000
        self.render_ms: deque = deque(maxlen=60)  # how long the last renders ahead took, ms

    def record(self, render_ms: float) -> None:
        self.render_ms.append(render_ms)
        if len(self.render_ms) >= 5:
            lead_ms = float(np.percentile(self.render_ms, 90)) + 1.0
            self.lead_ns = int(min(15.0, max(2.0, lead_ms)) * 1e6)


def next_action(now_ns: int, next_event_ns: int, hand_ns: int, lead_ns: int, ahead_due: bool) -> tuple[str, float]:
    """What the realtime loop does at sim time now_ns: ("ahead", 0) render the hand frame due at hand_ns now;
    ("sleep", s) until the next event or until the hand frame is to be rendered (at most 50 ms, to see a stop);
    ("advance", 0) to the event due. `ahead_due`: the next hand frame is rendered ahead and not yet."""
    if ahead_due and 0 < hand_ns - now_ns <= lead_ns:
        return "ahead", 0.0
    wait_ns = next_event_ns - now_ns
    if wait_ns > 0:
        until = min(wait_ns, hand_ns - now_ns - lead_ns) if ahead_due else wait_ns
        return "sleep", min(max(until, 0) * 1e-9, 0.05)
    return "advance", 0.0
