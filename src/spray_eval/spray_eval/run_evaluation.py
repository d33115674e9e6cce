"""The evaluation of a spray run from the simulator's truth and the graph's own messages, as plain data (no rclpy).

The evaluator node (`evaluator_node.py`) converts each message into one call here; the unit tests feed synthetic
sequences. `RunEvaluation` ties together:

- the leaves (`parse_leaf_text` of the `/sim/truth/leaves` markers: id, d, h1, h and the centroid),
- the spray samples (`/sim/truth/spray_target` + `/sim/truth/spray_error` of one stamp, the leaf the spray line
  meets found as the leaf nearest to the target centroid) and the nozzle state, fed to `metrics.SprayEvaluator`
  (the one definition of an effective spray). The simulator publishes no truth of its nozzle, so the nozzle's
  timeline is the planner's decisions: each `/planner/task_state` (stamp = the frame it answers, nozzle_open)
  acts at stamp + `NOZZLE_LATENCY`, the stack's latency model; a `/spray/nozzle` close with no decision yet (the
  planner publishes the command just before the state of the same frame; or its watchdog, the launcher's arm
  stop) acts no earlier than the next frame's decision would, nor before the latest truth received. A truth
  sample is judged once no later decision can act before it (decisions answer frames, so their stamps only
  grow): the result does not depend on the order in which the topics arrive,
- `NozzleTargetMonitor`: the nozzle must be open only while the latest features are STATUS_OK and fresh,
- `JointRangeMonitor`: the true joints' smallest margins to `arm_model.Q_MIN/Q_MAX`,
- `CropLeafMap`: scene-camera crop ids (base_link positions + the true base pose) -> leaf ids, so the task
  state log (crop ids) explains the leaves that were not sprayed effectively.

Times are message stamps in seconds (sim time in lockstep, wall time in realtime: the same clock for every topic).
"""

from __future__ import annotations

import collections
import math
import re
from dataclasses import dataclass

import numpy as np

from spray_core.arm_model import ACTIVE_JOINTS, Q_MAX, Q_MIN

from .metrics import HEIGHT_TOLERANCE, HORIZONTAL_TOLERANCE, SprayEvaluator, summarize

FEATURES_MAX_AGE = 0.1  # s: features older than this are no tracked target
# s: a command answering the frame stamped t acts in the simulator at t + one frame period + 10 ms (docs/DESIGN.md
# latency model, docs/ARCHITECTURE.md "Lockstep"); the nozzle command is timed the same way here
FRAME_PERIOD = 1.0 / 30.0  # s, the eye-in-hand camera's (the planner answers every frame)
NOZZLE_LATENCY = FRAME_PERIOD + 0.010
NOZZLE_REACTION = 0.1  # s: time the planner may take to close the nozzle after the features went bad

_LEAF_TEXT = re.compile(r"(\w+)=([-+0-9.eE]+)")


@dataclass
class LeafInfo:
    leaf_id: int
    diameter: float  # d, m
    canopy_height: float  # h1, m
    desired_height: float  # h = h1 + 2.8 d, m
    position: tuple  # centroid in odom, m


def parse_leaf_text(text: str) -> dict:
    """`"id=3 d=0.04 h1=0.1 h=0.212"` -> {"id": 3, "d": 0.04, "h1": 0.1, "h": 0.212}; ValueError if a key lacks."""
    values = {k: v for k, v in _LEAF_TEXT.findall(text or "")}
    missing = [k for k in ("id", "d", "h1", "h") if k not in values]
    if missing:
        raise ValueError(f"leaf marker text {text!r} lacks {', '.join(missing)}")
    out = {k: float(values[k]) for k in ("d", "h1", "h")}
    out["id"] = int(float(values["id"]))
    if not (out["d"] > 0 and out["h"] > 0):
        raise ValueError(f"leaf marker text {text!r}: d and h must be positive")
    return out


def nearest_leaf(leaves: dict, point, horizontal: bool = False) -> int | None:
    """Id of the leaf whose centroid is nearest to point (only x, y when horizontal); None without leaves."""
    if not leaves:
        return None
    p = np.asarray(point, float)
    k = 2 if horizontal else 3
    return min(leaves.values(), key=lambda lf: float(np.linalg.norm(np.asarray(lf.position[:k]) - p[:k]))).leaf_id


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (normalized here)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ------------------------------------------------------------------------------------------------ monitors
class NozzleTargetMonitor:
    """Counts the times the nozzle was open without a tracked target.

    The nozzle may be open only while the latest features are STATUS_OK and at most `max_age` s old. The planner
    needs a moment to react to features that went bad: the latest features may be not OK for up to `reaction`
    s (stamp time) before it counts. Checked at every `check(now)` (each truth sample) and when the nozzle opens.
    A violation episode starts when the condition first fails while open and ends when the nozzle closes or a
    tracked target is back; `episodes` counts them, `samples` the checks that failed.
    """

    def __init__(self, max_age: float = FEATURES_MAX_AGE, reaction: float = NOZZLE_REACTION):
        self.max_age = float(max_age)
        self.reaction = float(reaction)
        self.nozzle_open = False
        self.latest_stamp: float | None = None  # stamp of the latest features
        self.latest_ok = False
        self.bad_since: float | None = None  # stamp of the first not-OK features of the current bad run
        self.episodes = 0
        self.samples = 0
        self.open_checks = 0
        self.events: list = []  # (t, why) of each episode's start
        self._in_episode = False

    def features(self, stamp: float, ok: bool) -> None:
        self.latest_stamp, self.latest_ok = float(stamp), bool(ok)
        if ok:
            self.bad_since = None
        elif self.bad_since is None:
            self.bad_since = float(stamp)

    def nozzle(self, is_open: bool, now: float | None = None) -> None:
        was = self.nozzle_open
        self.nozzle_open = bool(is_open)
        if not self.nozzle_open:
            self._in_episode = False
        elif not was and now is not None:
            self.check(now)

    def why_not(self, now: float) -> str:
        """'' when the nozzle may be open at `now`, else why not."""
        if self.latest_stamp is None:
            return "no features received"
        if now - self.latest_stamp > self.max_age:
            return f"latest features {now - self.latest_stamp:.3f} s old"
        if not self.latest_ok and self.bad_since is not None and now - self.bad_since > self.reaction:
            return f"no tracked target for {now - self.bad_since:.3f} s"
        return ""

    def check(self, now: float) -> bool:
        """True when fine (nozzle closed, or open with a tracked target)."""
        if not self.nozzle_open:
            return True
        self.open_checks += 1
        why = self.why_not(float(now))
        if not why:
            self._in_episode = False
            return True
        self.samples += 1
        if not self._in_episode:
            self._in_episode = True
            self.episodes += 1
            self.events.append((round(float(now), 4), why))
        return False


class JointRangeMonitor:
    """Smallest margin of each true joint to its range (Q_MIN, Q_MAX); negative = past the range."""

    def __init__(self, names=ACTIVE_JOINTS, q_min=Q_MIN, q_max=Q_MAX):
        self.names = tuple(names)
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.min_margin = np.full(len(self.names), np.inf)
        self.min_margin_t = [None] * len(self.names)
        self.samples = 0
        self.out_of_range = 0  # samples with at least one joint past its range

    def sample(self, t: float, names, positions) -> None:
        """Positions by name (any order); raises ValueError when a joint is missing or not finite."""
        names = list(names)
        try:
            q = np.array([positions[names.index(n)] for n in self.names], float)
        except (ValueError, IndexError):
            raise ValueError(f"joint state lacks some of {self.names} (got {names})") from None
        if not np.all(np.isfinite(q)):
            raise ValueError("non-finite joint positions")
        margin = np.minimum(q - self.q_min, self.q_max - q)
        self.samples += 1
        if np.any(margin < 0):
            self.out_of_range += 1
        for i in np.flatnonzero(margin < self.min_margin):
            self.min_margin[i], self.min_margin_t[i] = margin[i], round(float(t), 4)

    def report(self) -> dict:
        return {
            n: {
                "min_margin": float(m) if self.samples else None,
                "at": self.min_margin_t[i],
                "q_min": float(self.q_min[i]),
                "q_max": float(self.q_max[i]),
            }
            for i, (n, m) in enumerate(zip(self.names, self.min_margin, strict=True))
        }


class CropLeafMap:
    """Scene-camera crop track ids -> leaf ids: each crop's base_link position, moved to odom by the true base
    pose nearest in time to the crops' stamp, is matched to the horizontally nearest leaf. The latest match wins
    (positions improve as a crop comes closer)."""

    def __init__(self, pose_history: int = 300):
        self.poses: collections.deque = collections.deque(maxlen=pose_history)  # (t, 4x4 odom_from_base)
        self.crop_to_leaf: dict[int, int] = {}

    def base_pose(self, t: float, T: np.ndarray) -> None:
        self.poses.append((float(t), np.asarray(T, float)))

    def pose_at(self, t: float) -> np.ndarray | None:
        if not self.poses:
            return None
        return min(self.poses, key=lambda p: abs(p[0] - t))[1]

    def crops(self, t: float, crops, leaves: dict) -> None:
        """crops: iterable of (crop id, (x, y, z) in base_link)."""
        T = self.pose_at(t)
        if T is None or not leaves:
            return
        for crop_id, p in crops:
            world = T[:3, :3] @ np.asarray(p, float) + T[:3, 3]
            self.crop_to_leaf[int(crop_id)] = nearest_leaf(leaves, world, horizontal=True)

    def leaf_of(self, crop_id: int) -> int | None:
        return self.crop_to_leaf.get(int(crop_id))


# ------------------------------------------------------------------------------------------- the whole run
@dataclass
class TaskEntry:
    t: float
    state: str
    reason: str
    crop_id: int
    nozzle_open: bool


class RunEvaluation:
    """Everything the evaluator node learns during a run; `results()` is the results.json document."""

    def __init__(
        self,
        spray_duration: float = 0.5,
        features_max_age: float = FEATURES_MAX_AGE,
        nozzle_reaction: float = NOZZLE_REACTION,
        nozzle_latency: float = NOZZLE_LATENCY,
    ):
        self.spray_duration = float(spray_duration)
        self.nozzle_latency = float(nozzle_latency)
        self._decided_open = False  # the latest decision of the task: nozzle open
        self._nozzle_cmds: collections.deque = collections.deque()  # (effective t, open) not yet applied
        self._last_effective = -math.inf
        self._horizon = -math.inf  # no command still to come can act before this
        self._spray_nozzle = False  # the nozzle state the truth samples are judged with
        self.leaves: dict[int, LeafInfo] = {}
        self.sprays: SprayEvaluator | None = None
        self._pending: collections.deque = collections.deque()  # truth samples not judged yet
        self.judged_t = -math.inf  # stamp of the latest truth sample judged (they are judged in order)
        self.nozzle_open = False
        self.nozzle_monitor = NozzleTargetMonitor(features_max_age, nozzle_reaction)
        self.joints = JointRangeMonitor()
        self.crop_map = CropLeafMap()
        self.task_log: list[TaskEntry] = []
        self._parts: dict = {}  # stamp -> {"target": point, "error": (horizontal, height)} until paired
        self._latest_target = self._latest_error = -math.inf
        self._bare_close: float | None = None  # time of a close received without its decision, not settled yet
        self.latest_t: float | None = None
        self.first_t: float | None = None  # first truth stamp (the start of the run)
        self.counts = collections.Counter()
        self.errors = collections.Counter()  # bad input, by kind
        self.simulator_status: dict = {}
        self.finished: str | None = None

    # --------------------------------------------------------------------------------------------- inputs
    def _now(self, t: float) -> None:
        self.latest_t = t if self.latest_t is None else max(self.latest_t, t)
        if self.first_t is None:
            self.first_t = t

    def set_leaves(self, leaves) -> bool:
        """leaves: iterable of LeafInfo. The first call fixes the row (the truth is latched and repeated);
        returns True when it was new."""
        if self.sprays is not None:
            return False
        self.leaves = {lf.leaf_id: lf for lf in leaves}
        if not self.leaves:
            return False
        self.sprays = SprayEvaluator(
            [(lf.leaf_id, lf.diameter, lf.desired_height) for lf in self.leaves.values()], self.spray_duration
        )
        self._drain()
        return True

    def features(self, t: float, ok: bool) -> None:
        self.counts["features"] += 1
        self.counts["features_ok"] += int(bool(ok))
        self.nozzle_monitor.features(t, ok)

    def nozzle(self, is_open: bool) -> None:
        self.counts["nozzle"] += 1
        if is_open and not self.nozzle_open:
            self.counts["nozzle_openings"] += 1
        self.nozzle_open = bool(is_open)
        self.nozzle_monitor.nozzle(is_open, self.latest_t)
        if not is_open and self._decided_open and self._bare_close is None:
            # a close with no decision yet: the state of the same frame follows (the planner publishes the command
            # first), or none does (its watchdog, the launcher's arm stop); settled by the next decision
            latest = self.latest_t if self.latest_t is not None else -math.inf
            self._bare_close = max(self._last_effective + FRAME_PERIOD, latest)

    def _nozzle_decision(self, effective: float, is_open: bool) -> None:
        effective = max(effective, self._last_effective)
        self._last_effective = effective
        self._nozzle_cmds.append((effective, bool(is_open)))
        self._horizon = max(self._horizon, effective)
        self._drain()

    def _settle_bare_close(self, next_decision: tuple | None) -> None:
        """A pending close without a decision: dropped when the next decision closes no later (it was that
        decision's command), else applied at the time it was received."""
        if self._bare_close is None:
            return
        at, self._bare_close = self._bare_close, None
        if next_decision is not None and not next_decision[1] and next_decision[0] <= at:
            return
        self._decided_open = False
        self._nozzle_decision(at, False)

    def spray_target(self, t: float, point) -> None:
        self._parts.setdefault(round(t, 6), {"t": float(t)})["target"] = tuple(float(v) for v in point)
        self._latest_target = max(self._latest_target, t)
        self._pair()

    def spray_error(self, t: float, horizontal_rel: float, height_rel: float) -> None:
        """One truth sample; paired with the spray target of the same stamp (in either order)."""
        self._now(t)
        self.counts["truth_samples"] += 1
        self.nozzle_monitor.check(t)
        horizontal_rel = float(horizontal_rel) if math.isfinite(horizontal_rel) else math.inf
        self._parts.setdefault(round(t, 6), {"t": float(t)})["error"] = (horizontal_rel, float(height_rel))
        self._latest_error = max(self._latest_error, t)
        self._pair()

    def _pair(self) -> None:
        """Samples whose stamp both topics have reached (each topic arrives in order): complete, or lost."""
        mark = round(min(self._latest_target, self._latest_error), 6)
        while self._parts:
            stamp = min(self._parts)
            if stamp > mark:
                break
            part = self._parts.pop(stamp)
            if "target" in part and "error" in part:
                self._pending.append((part["t"], part["target"], *part["error"]))
            else:
                self.errors[f"spray {'error' if 'target' in part else 'target'} missing for a truth stamp"] += 1
        self._drain()

    def _drain(self, final: bool = False) -> None:
        """Judge the truth samples no later nozzle command can still change (all of them when final)."""
        if self.sprays is None:
            return
        while self._pending and (final or self._pending[0][0] < self._horizon):
            t, target, horizontal_rel, height_rel = self._pending.popleft()
            while self._nozzle_cmds and self._nozzle_cmds[0][0] <= t:
                self._spray_nozzle = self._nozzle_cmds.popleft()[1]
            self.sprays.sample(t, self._spray_nozzle, nearest_leaf(self.leaves, target), horizontal_rel, height_rel)
            self.judged_t = t

    def joint_state(self, t: float, names, positions) -> None:
        self._now(t)
        self.joints.sample(t, names, positions)

    def task_state(self, t: float, state: str, reason: str, crop_id: int, nozzle_open: bool) -> None:
        """Every state message; the log keeps the changes (state, reason, crop or nozzle)."""
        self.counts["task_states"] += 1
        effective = float(t) + self.nozzle_latency
        self._settle_bare_close((effective, bool(nozzle_open)))
        self._decided_open = bool(nozzle_open)
        self._nozzle_decision(effective, bool(nozzle_open))
        last = self.task_log[-1] if self.task_log else None
        if last is None or (last.state, last.reason, last.crop_id, last.nozzle_open) != (
            state,
            reason,
            int(crop_id),
            bool(nozzle_open),
        ):
            self.task_log.append(TaskEntry(round(float(t), 4), state, reason, int(crop_id), bool(nozzle_open)))

    def base_pose(self, t: float, T) -> None:
        self.crop_map.base_pose(t, T)

    def crops(self, t: float, crops) -> None:
        self.counts["crop_arrays"] += 1
        self.crop_map.crops(t, crops, self.leaves)

    def simulator_diagnostics(self, message: str, values: dict) -> None:
        self.simulator_status = {"message": message, **values}
        if message.startswith("finished"):
            self.finished = message

    # -------------------------------------------------------------------------------------------- results
    def task_reasons(self) -> dict:
        """leaf id -> why the task did not spray it (effectively): its last ABORT reason, else a description of
        the last state the task reached for it, else whether the scene camera ever localized it."""
        by_leaf: dict[int, list[TaskEntry]] = collections.defaultdict(list)
        index: dict[int, int] = {}  # leaf -> index in the log of its last entry
        for i, e in enumerate(self.task_log):
            leaf = self.crop_map.leaf_of(e.crop_id) if e.crop_id >= 0 else None
            if leaf is not None:
                by_leaf[leaf].append(e)
                index[leaf] = i
        seen = set(self.crop_map.crop_to_leaf.values())
        out = {}
        for leaf_id in self.leaves:
            entries = by_leaf.get(leaf_id, [])
            aborts = [e for e in entries if e.state == "ABORT"]
            if aborts:
                out[leaf_id] = f"ABORT: {aborts[-1].reason}"
            elif entries and entries[-1].state == "RELEASE":
                continue  # the task sprayed it in full: the truth says what went wrong
            elif entries:
                last = entries[-1]
                nxt = next(
                    (e for e in self.task_log[index[leaf_id] + 1 :] if e.crop_id not in (-1, last.crop_id)), None
                )
                out[leaf_id] = (
                    f"dropped in {last.state} ({last.reason}): the task went on to crop {nxt.crop_id} ({nxt.reason})"
                    if nxt is not None
                    else f"run ended in {last.state}: {last.reason}"
                )
            elif self.sprays is not None and self.sprays.leaves[leaf_id].samples > 0:
                continue  # sprayed, though the task log names no crop of it: the truth says what went wrong
            elif leaf_id in seen:
                out[leaf_id] = "localized but never selected by the spray task"
            else:
                out[leaf_id] = "never localized by the scene camera"
        return out

    def settled_leaves(self) -> list[int]:
        """The leaves whose verdict no later input changes, while the run goes on: the task went on from the leaf
        (a later task state names a crop of another leaf; a leaf it never worked on: once it went on from one
        further along the row, larger x, the platform travels +x) and the truth is judged up to that moment and
        the nozzle latency. At the end (`results`) every leaf is final. In row order."""
        if self.sprays is None:
            return []
        moved_on: dict[int, float] = {}  # leaf -> stamp of the first task state of another leaf after its last
        current = None
        for e in self.task_log:
            leaf = self.crop_map.leaf_of(e.crop_id) if e.crop_id >= 0 else None
            if leaf is None:
                continue
            if current is not None and leaf != current:
                moved_on[current] = e.t
            moved_on.pop(leaf, None)  # worked on again: not done after all
            current = leaf
        worked = {self.crop_map.leaf_of(e.crop_id) for e in self.task_log if e.crop_id >= 0}
        done = {lf: t for lf, t in moved_on.items() if self.judged_t >= t + self.nozzle_latency}
        for lf in self.leaves:
            if lf in worked:
                continue
            later = [t for m, t in done.items() if self.leaves[m].position[0] > self.leaves[lf].position[0]]
            if later:
                done[lf] = min(later)
        return sorted(done, key=lambda lf: (self.leaves[lf].position[0], lf))

    def leaf_rows(self) -> list[dict]:
        """Each leaf's row of results.json as the truth judged so far makes it (the final ones: `results`)."""
        if self.sprays is None:
            return []
        return self._leaf_documents(self.sprays.results(self.task_reasons()))

    def _leaf_documents(self, rows) -> list[dict]:
        crops_of = collections.defaultdict(list)
        for c, lf in sorted(self.crop_map.crop_to_leaf.items()):
            crops_of[lf].append(c)
        leaves = []
        for r in rows:
            info = self.leaves[r.leaf_id]
            leaves.append(
                {
                    "id": r.leaf_id,
                    "d": info.diameter,
                    "h1": info.canopy_height,
                    "h": info.desired_height,
                    "position": list(info.position),
                    "sprayed": r.samples > 0,
                    "sprays": r.sprays,
                    "effective": r.effective(self.spray_duration),
                    "max_horizontal": _num(r.max_horizontal),
                    "max_height": _num(r.max_height),
                    "spray_time": r.spray_time,
                    "longest_spray": r.longest_spray,
                    "samples": r.samples,
                    "reason": r.reason,
                    "crop_ids": crops_of.get(r.leaf_id, []),
                }
            )
        return leaves

    def results(self) -> dict:
        """The document; judges every truth sample still waiting (call it at the end of the run)."""
        self._settle_bare_close(None)
        self._latest_target = self._latest_error = math.inf  # what is unpaired now stays so
        self._pair()
        self._drain(final=True)
        reasons = self.task_reasons()
        leaves, summary = [], {}
        if self.sprays is not None:
            rows = self.sprays.results(reasons)
            summary = summarize(rows, self.spray_duration)
            leaves = self._leaf_documents(rows)
        nm = self.nozzle_monitor
        margins = self.joints.report()
        finite = [m["min_margin"] for m in margins.values() if m["min_margin"] is not None]
        return {
            "complete": self.finished is not None,
            "finished": self.finished,
            "first_stamp": self.first_t,  # times below are stamps (s); in realtime wall time
            "tolerances": {
                "horizontal": HORIZONTAL_TOLERANCE,
                "height": HEIGHT_TOLERANCE,
                "spray_duration": self.spray_duration,
            },
            "leaves": leaves,
            "summary": {k: _num(v) for k, v in summary.items()},
            "joint_margins": margins,
            "min_joint_margin": min(finite) if finite else None,
            "joint_samples": self.joints.samples,
            "joint_samples_out_of_range": self.joints.out_of_range,
            "nozzle_open_without_target": nm.episodes,
            "nozzle_open_without_target_samples": nm.samples,
            "nozzle_open_checks": nm.open_checks,
            "nozzle_open_without_target_events": [list(e) for e in nm.events],
            "nozzle_target_rule": {"features_max_age": nm.max_age, "reaction": nm.reaction},
            "nozzle_latency": self.nozzle_latency,
            "counts": dict(self.counts),
            "input_errors": dict(self.errors),
            "simulator_status": self.simulator_status,
            "crop_to_leaf": {str(k): v for k, v in sorted(self.crop_map.crop_to_leaf.items())},
            "task_log": [
                {
                    "t": e.t,
                    "state": e.state,
                    "reason": e.reason,
                    "crop_id": e.crop_id,
                    "leaf_id": self.crop_map.leaf_of(e.crop_id) if e.crop_id >= 0 else None,
                    "nozzle_open": e.nozzle_open,
                }
                for e in self.task_log
            ],
        }


def best_leaf_rows(docs: dict) -> list[dict]:
    """Each leaf's row as the arm that did best on it judged it ({arm: {"leaves": rows}}): effective, else sprayed,
    else the longest spray, else the arm that said why not; with that arm's name ("arm", None if none sprayed it)."""
    best: dict = {}
    for name, doc in docs.items():
        for leaf in doc["leaves"]:
            rank = (leaf["effective"], leaf["sprayed"], leaf["longest_spray"], leaf["reason"] != "never sprayed")
            if leaf["id"] not in best or rank > best[leaf["id"]][0]:
                best[leaf["id"]] = (rank, {**leaf, "arm": name if leaf["sprayed"] else None})
    return [row for _, row in sorted(best.values(), key=lambda item: item[1]["id"])]


def merge_arm_results(docs: dict) -> dict:
    """results.json of a robot of several arms from each arm's `RunEvaluation.results()` ({arm name: document},
    front first): each leaf as the arm that did best on it saw it (effective, else sprayed, else the longest spray,
    else the arm that said why not), with that arm's name; the summary over those rows; the safety figures over
    every arm (nozzle open without a target summed, the least joint margin); each arm's own document under "arms"."""
    names = list(docs)
    leaves = best_leaf_rows(docs)
    sprayed = [lf for lf in leaves if lf["sprayed"]]
    n, eff = len(leaves), sum(bool(lf["effective"]) for lf in leaves)

    def stat(key, fn):
        vals = [lf[key] for lf in sprayed if lf[key] is not None]
        return float(fn(vals)) if vals else None

    summary = {
        "leaves": n,
        "effective": eff,
        "effective_rate": eff / n if n else None,
        "sprayed": len(sprayed),
        "mean_horizontal": stat("max_horizontal", np.mean),
        "worst_horizontal": stat("max_horizontal", np.max),
        "mean_height": stat("max_height", np.mean),
        "worst_height": stat("max_height", np.max),
    }
    margins = [d["min_joint_margin"] for d in docs.values() if d["min_joint_margin"] is not None]
    first = docs[names[0]]
    return {
        **first,
        "complete": all(d["complete"] for d in docs.values()),
        "leaves": leaves,
        "summary": summary,
        "min_joint_margin": min(margins) if margins else None,
        "joint_samples_out_of_range": sum(d["joint_samples_out_of_range"] for d in docs.values()),
        "nozzle_open_without_target": sum(d["nozzle_open_without_target"] for d in docs.values()),
        "nozzle_open_without_target_samples": sum(d["nozzle_open_without_target_samples"] for d in docs.values()),
        "arms": docs,
    }


def _num(v):
    """JSON-safe number: inf/nan -> None."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
