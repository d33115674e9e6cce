"""End-to-end latency of the spray graph from receive times keyed by the eye-in-hand image stamp (no rclpy).

Every message of the control chain keeps the hand image's stamp (image -> features -> twist -> joint command), so
a probe that subscribes to the four topics and notes, per stamp, when each stage reached it, gives the latency of
each stage. In realtime mode the stamps are wall clock (the simulator publishes an image when the wall clock
reaches its stamp), so `stamp` is the image's publication time.

    rec = StageRecorder()
    rec.note("image", stamp_ns, recv_ns)       # from the probe's callbacks, any order, any thread
    ...
    report = latency_report(rec.frames(), frame_period_s=1 / 30)
    print(format_report("potential_field", report))

Stages: `published` (the image's publication time, the DDS source timestamp: later than the stamp when the
simulator renders slower than real time), `image` (image received), `features`, `twist`, `command` (joint command
received). For each stamp only the first receive of a stage counts (the driver re-publishes its last command on
a timer with the same stamp). `end_to_end` is stamp -> command; `published->command` leaves the simulator's lag
behind the wall clock out.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field

import numpy as np

STAGES = ("published", "image", "features", "twist", "command")
# The intervals reported: (name, from stage or None for the stamp, to stage).
INTERVALS = (
    ("stamp->published", None, "published"),
    ("published->image", "published", "image"),
    ("image->features", "image", "features"),
    ("features->twist", "features", "twist"),
    ("twist->command", "twist", "command"),
    ("end_to_end", None, "command"),
    ("published->command", "published", "command"),
)


class StageRecorder:
    """Receive times (ns) per stamp (ns) and stage; thread safe; the first receive of a stage wins."""

    def __init__(self):
        self._lock = threading.Lock()
        self._frames: dict[int, dict[str, int]] = {}
        self.repeats = dict.fromkeys(STAGES, 0)  # receives of a stage already noted for that stamp

    def note(self, stage: str, stamp_ns: int, recv_ns: int) -> None:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}; stages are {STAGES}")
        with self._lock:
            frame = self._frames.setdefault(int(stamp_ns), {})
            if stage in frame:
                self.repeats[stage] += 1
            else:
                frame[stage] = int(recv_ns)

    def frames(self) -> dict[int, dict[str, int]]:
        with self._lock:
            return {s: dict(f) for s, f in self._frames.items()}


def percentile_summary(values_s) -> dict:
    """{"n", "median_ms", "p99_ms", "max_ms"} of durations in seconds (NaN for no data)."""
    v = np.asarray(list(values_s), dtype=float)
    if v.size == 0:
        return {"n": 0, "median_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {
        "n": int(v.size),
        "median_ms": float(np.median(v) * 1e3),
        "p99_ms": float(np.percentile(v, 99) * 1e3),
        "max_ms": float(v.max() * 1e3),
    }


def stage_durations(frames: dict[int, dict[str, int]]) -> dict[str, list[float]]:
    """Seconds per interval of INTERVALS, over the frames that have both ends of it."""
    out: dict[str, list[float]] = {name: [] for name, _, _ in INTERVALS}
    for stamp in sorted(frames):
        f = frames[stamp]
        for name, a, b in INTERVALS:
            if b in f and (a is None or a in f):
                start = stamp if a is None else f[a]
                out[name].append((f[b] - start) * 1e-9)
    return out


def control_periods(frames: dict[int, dict[str, int]], frame_period_s: float, tolerance: float = 0.25) -> list:
    """Seconds between the joint commands answering consecutive images: image stamps one frame period apart
    (within `tolerance` of a period), both answered."""
    stamps = sorted(s for s, f in frames.items() if "command" in f)
    period_ns = frame_period_s * 1e9
    out = []
    for a, b in zip(stamps, stamps[1:], strict=False):
        if abs((b - a) - period_ns) <= tolerance * period_ns:
            out.append((frames[b]["command"] - frames[a]["command"]) * 1e-9)
    return out


@dataclass
class LatencyReport:
    intervals: dict  # name -> percentile_summary
    period: dict  # percentile_summary of control_periods
    images: int  # images the probe received
    unanswered: int  # of those, no joint command for its stamp
    missing_stage: dict  # stage -> frames with an image and a command but not that stage (probe losses)
    without_image: int  # stamps seen downstream whose image the probe did not receive
    extra: dict = field(default_factory=dict)


def latency_report(frames: dict[int, dict[str, int]], frame_period_s: float) -> LatencyReport:
    with_image = {s: f for s, f in frames.items() if "image" in f}
    unanswered = sum(1 for f in with_image.values() if "command" not in f)
    missing = {
        st: sum(1 for f in with_image.values() if "command" in f and st not in f) for st in ("features", "twist")
    }
    durations = stage_durations(frames)
    return LatencyReport(
        intervals={name: percentile_summary(v) for name, v in durations.items()},
        period=percentile_summary(control_periods(frames, frame_period_s)),
        images=len(with_image),
        unanswered=unanswered,
        missing_stage=missing,
        without_image=len(frames) - len(with_image),
    )


def format_report(label: str, r: LatencyReport) -> str:
    lines = [
        f"{label}: {r.images} images received, {r.unanswered} without a joint command, "
        f"{r.without_image} stamps seen downstream only, stage gaps {r.missing_stage}"
    ]
    for name, _, _ in INTERVALS:
        s = r.intervals[name]
        lines.append(
            f"  {name:16s} median {s['median_ms']:7.2f} ms   p99 {s['p99_ms']:7.2f} ms   "
            f"max {s['max_ms']:7.2f} ms   (n={s['n']})"
        )
    p = r.period
    lines.append(
        f"  {'control period':16s} median {p['median_ms']:7.2f} ms   p99 {p['p99_ms']:7.2f} ms   "
        f"max {p['max_ms']:7.2f} ms   (n={p['n']})"
    )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- CPU use
def parse_proc_stat(text: str) -> tuple[int, int]:
    """(utime, stime) in clock ticks from the text of /proc/<pid>/stat (the command may hold spaces and ')')."""
    rest = text[text.rfind(")") + 2 :].split()
    # rest[0] is field 3 (state); utime and stime are fields 14 and 15
    return int(rest[11]), int(rest[12])


def cpu_seconds(pid: int) -> float:
    """user + system CPU seconds of a process so far (raises OSError when it is gone)."""
    with open(f"/proc/{pid}/stat") as f:
        ut, st = parse_proc_stat(f.read())
    return (ut + st) / os.sysconf("SC_CLK_TCK")


def cpu_use(before: dict, after: dict, wall_s: float) -> dict:
    """name -> CPU seconds per wall second between two {name: cpu_seconds} samples (names in both)."""
    if wall_s <= 0:
        raise ValueError(f"wall time must be > 0, got {wall_s}")
    return {n: (after[n] - before[n]) / wall_s for n in before if n in after}
