"""Which arm sprays which crop, for several arms on one robot (issue 20; no ROS).

The scene camera's crops are shared by every arm. Along the row the task is one-dimensional: crop j passes an
arm's reachable stretch [x_min, x_max] of base_link x at the platform speed v, and to spray it the nozzle must move
with it for the whole spray (duration T) inside that stretch. Between two sprays of one arm (crop i, then crop j a
distance D further up the row) the nozzle makes, in the crops' frame, a rest-to-rest move of D: with acceleration
a and a speed bound V + v relative to the crops (V over the ground) it takes

    t(D) = 2 √(D / a)                 if √(D a) ≤ V + v
           D / (V + v) + (V + v) / a  otherwise.

(The offline ceiling gives an arm the joints' own move times instead, `ArmAlongRow.move_time`:
spray_eval.kinematic_ceiling.MoveTimes. The online scheduler keeps the constant a and V.)

The greedy rule (`greedy_assignment`; spray_eval.kinematic_ceiling imports these functions from here, and its
ceiling, the best schedule of all, searches on top of `spray_slot`): each crop in turn, in the order of the row,
goes to the arm that can spray it with the most time to spare (the latest end of the spray its stretch allows
minus the end it would have), each arm spraying its crops as early as it can (when the crop enters its stretch,
or when the move from its previous crop ends, plus `settle` s to converge); a crop no arm can spray is skipped.
With one arm this is `greedy_sprays`.

`CropScheduler` is the same rule online, for the crop scheduler node (spray_planner/scheduler_node.py):

- **Assignment.** Each crop seen (id, x, y, z in base_link at time t; `update`) goes to the arm with the most time
  to spare, accounting for the crops already given to that arm, in the order of the row, and for what the arm is
  doing now (the crop it works on, the spray it started, the one it sprayed last), as `greedy_assignment` does.
  An arm takes a crop only if the crop's spray ends inside its stretch (spare ≥ 0), if the arm is free to begin
  it at least `min_window_time` before the crop leaves its stretch (the planner starts a crop only with that long
  left: spray_planner/crop_memory.py), and if its other crops keep their time. Ties go to the arm listed first
  (the front arm, the one a crop meets first). An assignment is kept (no reshuffling as the estimates move).
- **Started.** Once an arm's task state names the crop (PREPOSITION, TARGET or SPRAY: `report`), the assignment
  is kept for good; an arm whose planner starts a crop another arm was given but had not begun takes it over (the
  arm that acts decides, so two arms never work one crop on the scheduler's account), and a second arm starting a
  crop the first works on is recorded as a conflict.
- **Re-assignment.** A crop goes to another arm with time to spare when its arm misses it (an ABORT naming it, or
  the arm moving on to another crop or to IDLE without a RELEASE of it: the planner publishes only the last state
  of a frame, so a skip or a crop leaving the window shows as the next crop's PREPOSITION) or falls behind (its
  arm has not started it, busy on an earlier crop or idle, when its latest start passes: `min_window_time` before
  it leaves the arm's stretch, after which that arm's planner would not start it any more). The arm that missed
  or fell behind is not given that crop again.
- **One arm per crop.** Each crop has at most one arm (`assignment`); the node publishes each arm only its own.
- **Audit.** Every decision (time, crop id, arm or none, reason, spare time) is recorded (`decisions`) and
  returned by the call that made it: the node publishes them on /scheduler/decisions.

No separation distance is checked here: the arms' regions are kept apart by the layout. `RobotGeometry.load`
refuses arms whose waist axes are closer than `min_arm_separation()` (2 × ARM_HORIZONTAL_EXTENT, no frame of an arm
gets further than that from its waist axis), so two arms can never touch whatever their joints do, and their
reachable stretches of the row are disjoint (robot_two_arms.yaml: 0.42 m apart): an arm never enters another's
space, and a crop assigned to one arm lies outside the other's reach while that one sprays it.

The platform must move forward (at least `min_speed`): standing or reversing, no crop passes an arm's stretch in a
time the rule can reckon with, so no assignment is made or changed (those made are kept). Without a speed (the
node: platform velocity missing, stale or not finite) nothing is decided either, and afterwards a crop not seen
again since is not scheduled (its place along the row is a guess: the travel through the gap is not known).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from spray_core.config import setting

# ---------------------------------------------------------------------------------------- the greedy rule

# s: more time to spare by no more than this is a tie, which goes to the arm listed first (the front one). Two idle
# arms with stretches of one length give a lone crop the same time to spare, which the rounding of the sums
# otherwise handed to either.
TIE = 1e-9


@dataclass(frozen=True)
class ArmAlongRow:
    x_min: float  # m, reachable stretch of the row in base_link x
    x_max: float
    accel: float  # m/s², along the row
    speed: float  # m/s over the ground
    # (spray's end x in base_link, distance D up the row) -> s of the move between two sprays, instead of the
    # rest-to-rest move at `accel` and `speed`: the joints' own capacity where the nozzle is
    # (spray_eval.kinematic_ceiling.MoveTimes). None: `rest_to_rest_time`.
    move_time: Callable[[float, float], float] | None = None


def rest_to_rest_time(distance: float, accel: float, speed_bound: float) -> float:
    """Shortest time of a move over `distance` from rest to rest with |acceleration| ≤ accel, |speed| ≤ bound."""
    if distance <= 0:
        return 0.0
    if np.sqrt(distance * accel) <= speed_bound:
        return 2.0 * np.sqrt(distance / accel)
    return distance / speed_bound + speed_bound / accel


def greedy_sprays(leaf_x, platform_speed: float, arm: ArmAlongRow, spray: float = 0.5, settle: float = 0.0) -> list:
    """Indices (into the sorted leaf positions) of the leaves the greedy schedule sprays with one arm.

    `leaf_x`: the leaves' x in base_link at t = 0 (the platform then drives at `platform_speed` > 0)."""
    return [i for i, _ in greedy_assignment(leaf_x, platform_speed, [arm], spray, settle)]


def arms_in_a_line(arm: ArmAlongRow, count: int, gap: float = 0.0) -> list[ArmAlongRow]:
    """`count` copies of `arm` mounted one behind the other along the row, each stretch starting `gap` m behind the
    one before it ends: the arms' regions kept apart, so two arms never share a stretch of the row."""
    if count < 1 or gap < 0:
        raise ValueError(f"need at least one arm and a gap >= 0, got {count} arms, gap {gap}")
    pitch = arm.x_max - arm.x_min + gap
    return [
        replace(
            arm, x_min=arm.x_min - k * pitch, x_max=arm.x_max - k * pitch, move_time=_moved(arm.move_time, k * pitch)
        )
        for k in range(count)
    ]


def _moved(move_time, behind: float):
    """`move_time` of an arm mounted `behind` m further back: its spray ends that much further back in base_link."""
    if move_time is None or behind == 0:
        return move_time
    return lambda x_from, distance: move_time(x_from + behind, distance)


def check_layout(platform_speed: float, arms) -> float:
    """The platform speed (m/s) of a schedule of `arms`; ValueError unless it moves and every arm can spray."""
    if not platform_speed > 0 or not arms:
        raise ValueError("need a moving platform and at least one arm")
    for arm in arms:
        if not arm.accel > 0 or not arm.x_max > arm.x_min:
            raise ValueError("need a positive acceleration and a non-empty stretch for every arm")
    return float(platform_speed)


def spray_slot(arm: ArmAlongRow, p: float, last, v: float, spray: float, settle: float, available, a: int, i: int):
    """(start, spare) s of `arm`'s spray of leaf `i` at base_link x `p` (at t = 0) after its last spray `last`
    ((leaf x, start) or None): as early as the leaf's entry into the stretch and the rest-to-rest move from the
    last leaf allow, plus `settle`, then past the jolts of `available(a, i, start)`; spare < 0: the spray would not
    end inside the stretch."""
    start = max((p - arm.x_max) / v, 0.0)
    if last is not None:
        p_prev, s_prev = last
        end = s_prev + spray
        if arm.move_time is None:
            move = rest_to_rest_time(p - p_prev, arm.accel, arm.speed + v)
        else:  # from where the last spray ended: its leaf's x then
            move = arm.move_time(p_prev - v * end, p - p_prev)
        start = max(start, end + move)
    start += settle
    if available is not None:
        start = available(a, i, start)
    return start, (p - arm.x_min) / v - (start + spray)  # the spray must end inside the stretch


def greedy_assignment(
    leaf_x, platform_speed: float, arms, spray: float = 0.5, settle: float = 0.0, available=None
) -> list[tuple[int, int]]:
    """(leaf index, arm index) of each leaf the greedy schedule sprays with several arms, in the order of the row.

    Each leaf in turn goes to the arm that can spray it with the most time to spare (the latest end of the spray
    its stretch allows minus the end it would have; a tie within `TIE` to the arm listed first), among those that
    can at all: each arm on its own as
    `greedy_sprays` (its stretch, its previous leaf's move and settling); a leaf no arm can spray is skipped. With
    one arm this is the one-arm greedy schedule of the module docstring. `available(arm index, leaf index, start)`:
    the earliest start from `start` on at which that arm's spray of that leaf is not spoilt (the platform's jolts:
    `kinematic_ceiling.jolt_free_start`), inf if none."""
    arms = list(arms)
    v = check_layout(platform_speed, arms)
    order = np.argsort(leaf_x)
    xs = np.asarray(leaf_x, dtype=float)[order]
    done: list[tuple[int, int]] = []
    last: list[tuple[float, float] | None] = [None] * len(arms)  # per arm: (leaf x, spray start) of its last spray
    for i, p in zip(order, xs, strict=True):
        best = None  # (spare, arm index, start)
        for a, arm in enumerate(arms):
            start, spare = spray_slot(arm, float(p), last[a], v, spray, settle, available, a, int(i))
            if spare >= 0.0 and (best is None or spare > best[0] + TIE):
                best = (spare, a, start)
        if best is not None:
            _, a, start = best
            done.append((int(i), a))
            last[a] = (p, start)
    return done


# ------------------------------------------------------------------------------------------ online rule

ACTIVE_STATES = ("PREPOSITION", "TARGET", "SPRAY")  # SprayTaskState.state values of an arm working a crop
SPRAY, RELEASE, ABORT, IDLE = "SPRAY", "RELEASE", "ABORT", "IDLE"


@dataclass(frozen=True)
class SchedulerSettings:
    """The assignment rule's settings (the crop scheduler node's parameters, flat)."""

    spray_duration: float = setting(0.5, "nozzle open time per crop (the planner's)", unit="s", range=(0.05, 5.0))
    # the planner takes 0.15-0.2 s from the leaf wholly in view to the spray, ~0.26 s from its first sight; reckoning
    # 0.1 s plans slightly optimistically, and an arm that then falls behind frees the crop: two arms spray the most
    # leaves with it (PLANNER_DECISIONS.md §9.21: 0 / 0.05 / 0.1 / 0.2 / 0.3 s tried)
    settle: float = setting(
        0.1, "time an arm takes to converge on a crop once there, before its spray", unit="s", range=(0.0, 5.0)
    )
    min_window_time: float = setting(
        1.2,
        "an arm is given a crop only if free this long before the crop leaves its stretch, and falls behind when "
        "still not on it then (the planner's min_window_time)",
        unit="s",
        range=(0.0, 10.0),
    )
    # the planner's rendezvous brakes at 1.2 m/s² (the arm reaches ~1.8 m/s² along the row) and prepositions at
    # up to 0.6 m/s: the moves it makes, not the arm's ceiling
    arm_accel: float = setting(
        1.2,
        "an arm's acceleration along the row between two crops (the planner's rendezvous_accel)",
        unit="m/s²",
        range=(0.01, 20.0),
    )
    arm_speed: float = setting(
        0.6,
        "an arm's speed bound along the row over the ground (the planner's preposition_speed)",
        unit="m/s",
        range=(0.01, 5.0),
    )
    min_speed: float = setting(
        0.02, "below this platform speed no assignment is made or changed", unit="m/s", range=(0.001, 1.0)
    )
    forget_after: float = setting(
        3.0, "a crop not seen for this long and past every arm's stretch is forgotten", unit="s", range=(0.1, 60.0)
    )


@dataclass(frozen=True)
class SeenCrop:
    """A crop as the scene camera saw it: id, position in base_link at the update's time, diameter (m, 0: none)."""

    id: int
    x: float
    y: float
    z: float
    diameter: float = 0.0


Stretch = tuple[float, float]


@dataclass(frozen=True)
class SchedulerArm:
    """One arm as the rule sees it: its name, its reachable stretch of base_link x for a crop (None: out of its
    reach; `stretch_from_window` makes one from the arm's kinematics) and its moves along the row."""

    name: str
    stretch: Callable[[SeenCrop], Stretch | None]
    accel: float = 1.2  # m/s²
    speed: float = 0.6  # m/s over the ground

    @classmethod
    def along_row(cls, name: str, arm: ArmAlongRow) -> SchedulerArm:
        """An arm with the same stretch for every crop (the kinematic ceiling's model)."""
        stretch = (float(arm.x_min), float(arm.x_max))
        return cls(name, lambda _crop: stretch, arm.accel, arm.speed)


def stretch_from_window(base_from_arm, joint_margin: float, height_factor: float, default_diameter: float, arm=None):
    """An arm's stretch function: `ArmOnRobot.reachable_window` at the crop's y and spray height (its z +
    height_factor · d, as the planner's crop memory), the tool held at heading 0 in base_link (the simulator's ready
    pose, which the planner holds); the window sweeps base_link x around the arm's own mount (arm_bridge)."""
    from spray_core import transforms as tf
    from spray_core.arm_model import ArmModel

    from .arm_bridge import ArmOnRobot

    T = np.array(base_from_arm, dtype=float)
    robot_arm = ArmOnRobot(arm if arm is not None else ArmModel(), T)
    yaw = -tf.yaw_of(T[:3, :3])  # tool heading in the arm frame for heading 0 in base_link

    def stretch(crop: SeenCrop) -> Stretch | None:
        d = crop.diameter if math.isfinite(crop.diameter) and crop.diameter > 0 else default_diameter
        return robot_arm.reachable_window(crop.y, crop.z + height_factor * d, yaw, joint_margin)

    return stretch


@dataclass(frozen=True)
class Decision:
    """One decision for the audit: at time t (s), crop `crop_id` to `arm` ("" = none), why, and the time to spare
    (s: the latest end of its spray in the arm's stretch minus the planned end; NaN when none applies)."""

    t: float
    crop_id: int
    arm: str
    reason: str
    spare: float

    @property
    def kind(self) -> str:
        """The reason's first word: assigned, unassigned, re-assigned, taken, conflict."""
        return self.reason.split(":", 1)[0]


@dataclass
class _Crop:
    id: int
    p: float  # m, position along the row: base_link x + the platform's travel, at the last sighting
    y: float
    z: float
    diameter: float
    seen: float  # s, last sighting
    stretches: tuple  # per arm: (x_min, x_max) or None
    arm: int | None = None  # the arm it is assigned to
    started: bool = False  # ... and that arm has begun it
    sprayed: bool = False
    excluded: set = field(default_factory=set)  # arms that missed it or fell behind on it
    trusted: bool = True  # its position along the row is known: seen since the platform's travel last was
    why: str = ""  # what freed it, for the reason of the next decision about it
    last_arm: int | None = -1  # the arm of its last decision (None: none; -1: no decision yet)


@dataclass
class _Arm:
    spec: SchedulerArm
    state: str = IDLE
    crop: int = -1  # the crop its task state names while active
    spray_start: float | None = None  # s, when it entered SPRAY on that crop
    anchor: tuple[float, float] | None = None  # (row position, spray start) of the crop it sprayed last


@dataclass
class _Plan:
    start: float  # s, planned spray start
    spare: float  # s
    ok: bool  # spare >= 0 and the arm free `min_window_time` before the crop leaves


class CropScheduler:
    def __init__(self, arms: Iterable[SchedulerArm], settings: SchedulerSettings | None = None):
        self.arms = [_Arm(a) for a in arms]
        if not self.arms:
            raise ValueError("the crop scheduler needs at least one arm")
        names = [a.spec.name for a in self.arms]
        if len(set(names)) != len(names):
            raise ValueError(f"arm names repeat: {names}")
        for a in self.arms:
            if not (a.spec.accel > 0 and a.spec.speed > 0):
                raise ValueError(f"arm {a.spec.name!r}: needs a positive acceleration and speed")
        self.cfg = settings or SchedulerSettings()
        self._index = {n: k for k, n in enumerate(names)}
        self.crops: dict[int, _Crop] = {}
        self.decisions: list[Decision] = []
        self.rejected = 0  # crops with a non-finite position, ignored
        self.speed: float | None = None  # m/s, the platform's along the row (None: unknown)
        self._travel = 0.0  # m, the platform's travel at self._t
        self._t: float | None = None
        self._usable = False  # a forward speed known: decisions can be made
        self._blind = False  # an update came without a speed: the travel since is a guess

    # ---------------------------------------------------------------------------------------------- inputs
    @property
    def arm_names(self) -> list[str]:
        return [a.spec.name for a in self.arms]

    def update(self, t: float, crops: Iterable[SeenCrop], speed: float | None) -> list[Decision]:
        """The crops the scene camera sees at time t (s) and the platform's speed along the row (m/s; None:
        unknown or untrustworthy: the crops are remembered, nothing is decided); returns the new decisions."""
        self._advance(t, speed)
        for c in crops:
            self._see(c, t)
        return self._schedule(t)

    def report(self, arm: str, t: float, state: str, crop_id: int, reason: str = "") -> list[Decision]:
        """An arm's task state (SprayTaskState: state, crop_id, reason) at time t; returns the new decisions."""
        k = self._index[arm]
        a = self.arms[k]
        new: list[Decision] = []
        working = a.crop if a.state in ACTIVE_STATES else -1
        crop_id = int(crop_id)
        if state in ACTIVE_STATES and crop_id >= 0:
            if working not in (-1, crop_id):
                self._missed(k, working, f"went on to crop {crop_id} without spraying it")
            if state == SPRAY and not (a.state == SPRAY and a.crop == crop_id):
                a.spray_start = t
            elif state != SPRAY and a.crop != crop_id:
                a.spray_start = None
            a.state, a.crop = state, crop_id
            self._started(k, crop_id, t, new)
        elif state == RELEASE and crop_id >= 0:
            c = self.crops.get(crop_id)
            if c is not None:
                c.sprayed = True
                start = a.spray_start if a.spray_start is not None else t - self.cfg.spray_duration
                a.anchor = (c.p, start)
            a.state, a.crop, a.spray_start = RELEASE, -1, None
        else:  # ABORT, IDLE, or a state without a crop
            if state == ABORT and crop_id >= 0:
                self._missed(k, crop_id, f"aborted: {reason}" if reason else "aborted")
            if working not in (-1, crop_id):
                self._missed(k, working, f"went {state} without spraying it")
            a.state, a.crop, a.spray_start = state, -1, None
        new += self._schedule(t) if self._t is not None else []
        return new

    # ------------------------------------------------------------------------------------------- outputs
    @property
    def assignment(self) -> dict[int, str]:
        """{crop id: arm name} of every crop assigned and not yet sprayed."""
        return {c.id: self.arms[c.arm].spec.name for c in self.crops.values() if c.arm is not None and not c.sprayed}

    def assigned(self, arm: str) -> list[int]:
        """The crops of `arm` still to spray (the one it works on included), in the order of the row."""
        k = self._index[arm]
        return [c.id for c in sorted(self.crops.values(), key=lambda c: c.p) if c.arm == k and not c.sprayed]

    def position_at(self, crop_id: int, t: float) -> tuple[float, float, float]:
        """Where the crop is predicted at time t (base_link): its last sighting moved back by the platform's travel."""
        c = self.crops[crop_id]
        return (c.p - self._travel_at(t), c.y, c.z)

    # ---------------------------------------------------------------------------------------- internals
    def _travel_at(self, t: float) -> float:
        if self._t is None or self.speed is None:
            return self._travel
        return self._travel + self.speed * (t - self._t)

    def _advance(self, t: float, speed: float | None) -> None:
        """The platform's travel integrated to t with the speed known until now (through a stretch without one:
        the last known, a guess); then the new speed. The first speed after such a stretch makes every crop not
        seen since untrusted: its place along the row is not known, so it is not scheduled until seen again."""
        if self._t is not None and t > self._t and self.speed is not None:
            self._travel += self.speed * (t - self._t)
        if self._t is None or t > self._t:
            self._t = t
        known = speed is not None and math.isfinite(speed)
        if not known:
            self._blind = True
        else:
            if self._blind:
                for c in self.crops.values():
                    c.trusted = False
                self._blind = False
            self.speed = float(speed)
        self._usable = known and speed >= self.cfg.min_speed

    def _see(self, crop: SeenCrop, t: float) -> None:
        values = (crop.x, crop.y, crop.z)
        if not all(math.isfinite(float(v)) for v in values):
            self.rejected += 1
            return
        p = float(crop.x) + self._travel_at(t)
        stretches = tuple(a.spec.stretch(crop) for a in self.arms)
        c = self.crops.get(int(crop.id))
        if c is None:
            self.crops[int(crop.id)] = _Crop(int(crop.id), p, crop.y, crop.z, crop.diameter, t, stretches)
        elif t >= c.seen:
            c.p, c.y, c.z, c.diameter, c.seen, c.stretches = p, crop.y, crop.z, crop.diameter, t, stretches
            c.trusted = True

    def _decide(self, t: float, c: _Crop, arm: int | None, reason: str, spare: float, out: list) -> None:
        d = Decision(t, c.id, "" if arm is None else self.arms[arm].spec.name, reason, float(spare))
        self.decisions.append(d)
        out.append(d)
        c.last_arm = arm

    def _started(self, k: int, crop_id: int, t: float, out: list) -> None:
        """Arm k's planner has begun `crop_id`: the crop is that arm's for good (or a conflict)."""
        c = self.crops.get(crop_id)
        if c is None or c.sprayed:
            return
        if c.arm == k:
            c.started = True
            return
        other = c.arm
        name = self.arms[k].spec.name
        if other is not None and c.started and self.arms[other].crop == crop_id:
            self._decide(
                t,
                c,
                other,
                f"conflict: {name} started it while {self.arms[other].spec.name} works on it; "
                f"kept with {self.arms[other].spec.name}",
                math.nan,
                out,
            )
            return
        was = "" if other is None else f" (was {self.arms[other].spec.name}'s, not yet begun)"
        c.arm, c.started, c.why = k, True, ""
        self._decide(t, c, k, f"taken: {name}'s planner started it{was}", math.nan, out)

    def _missed(self, k: int, crop_id: int, why: str) -> None:
        """Arm k gave up `crop_id`: it is freed for another arm (the next `_schedule` decides) and never k's again."""
        c = self.crops.get(crop_id)
        if c is None or c.sprayed:
            return
        c.excluded.add(k)
        if c.arm == k:
            c.arm, c.started = None, False
            c.why = f"{self.arms[k].spec.name} missed it ({why})"

    def _times(self, c: _Crop, k: int, now: float) -> tuple[float, float] | None:
        """(entry, exit) s: when the crop enters and leaves arm k's stretch at the current speed."""
        st = c.stretches[k]
        if st is None:
            return None
        x = c.p - self._travel_at(now)
        v = self.speed
        return now + (x - st[1]) / v, now + (x - st[0]) / v

    def _plan(self, k: int, now: float, extra: _Crop | None = None) -> dict[int, _Plan]:
        """Arm k's schedule of its crops still to spray (plus `extra`), as greedy_assignment reckons it: the crop it
        works on first, then the others in the order of the row, each sprayed as early as its stretch, the move
        from the previous one and the settling allow."""
        a, cfg, v = self.arms[k], self.cfg, self.speed
        queue = [c for c in self.crops.values() if c.arm == k and not c.sprayed]
        if extra is not None:
            queue.append(extra)
        working = a.crop if a.state in ACTIVE_STATES else -1
        queue.sort(key=lambda c: (c.id != working, c.p))
        prev = a.anchor
        plans: dict[int, _Plan] = {}
        for c in queue:
            times = self._times(c, k, now)
            if times is None:
                plans[c.id] = _Plan(math.inf, -math.inf, False)
                continue
            entry, leave = times
            on_it = c.id == working and c.started
            if on_it and a.state == SPRAY and a.spray_start is not None:
                start = a.spray_start
            else:
                start = max(entry, now)
                if prev is not None:
                    move = rest_to_rest_time(abs(c.p - prev[0]), a.spec.accel, a.spec.speed + v)
                    start = max(start, prev[1] + cfg.spray_duration + move)
                start += cfg.settle
            spare = leave - (start + cfg.spray_duration)
            free = now if prev is None else max(now, prev[1] + cfg.spray_duration)
            # the crop it works on is its own: the planner decides whether it still makes it
            ok = on_it or (spare >= 0.0 and free <= leave - cfg.min_window_time)
            plans[c.id] = _Plan(start, spare, ok)
            if ok:
                prev = (c.p, start)
        return plans

    def _candidate(self, k: int, c: _Crop, now: float) -> tuple[float, float, str]:
        """(usable spare, spare, note) of crop c on arm k: its time to spare if arm k can take it (else -inf), its
        time to spare on that arm all the same (NaN: out of reach or excluded), and a word why."""
        if k in c.excluded:
            return -math.inf, math.nan, "gave it up"
        if c.stretches[k] is None:
            return -math.inf, math.nan, "out of reach"
        before = self._plan(k, now)
        after = self._plan(k, now, c)
        mine = after[c.id]
        hurt = [i for i, p in before.items() if p.ok and not after[i].ok]
        if hurt:
            return -math.inf, mine.spare, f"{mine.spare:+.2f} s, would make crop {hurt[0]} late"
        if not mine.ok:
            busy = "" if mine.spare < 0 else ", but not free in time"
            return -math.inf, mine.spare, f"{mine.spare:+.2f} s{busy}"
        return mine.spare, mine.spare, f"{mine.spare:+.2f} s"

    def _behind(self, now: float) -> None:
        """Crops whose arm has not begun them by their latest start (busy on an earlier crop, or idle) are freed."""
        for c in self.crops.values():
            if c.arm is None or c.started or c.sprayed or not c.trusted:
                continue
            times = self._times(c, c.arm, now)
            if times is not None and now < times[1] - self.cfg.min_window_time:
                continue
            a = self.arms[c.arm]
            if times is None:
                c.why = f"out of {a.spec.name}'s reach now"
            else:
                doing = f"busy on crop {a.crop}" if a.state in ACTIVE_STATES and a.crop >= 0 else "idle"
                c.why = f"{a.spec.name} fell behind ({doing} at the crop's latest start)"
            c.excluded.add(c.arm)
            c.arm = None

    def _schedule(self, now: float) -> list[Decision]:
        out: list[Decision] = []
        if not self._usable:
            for c in self.crops.values():  # freed by a miss: said at once, re-assigned once a speed is known
                if c.why and c.arm is None and c.last_arm is not None and not c.sprayed:
                    self._decide(now, c, None, f"unassigned: {c.why}; no platform speed to re-assign it", math.nan, out)
            return out
        self._behind(now)
        for c in sorted(self.crops.values(), key=lambda c: c.p):
            if c.arm is not None or c.sprayed or not c.trusted:
                continue
            self._assign(c, now, out)
        self._forget(now)
        return out

    def _assign(self, c: _Crop, now: float, out: list) -> None:
        best, notes, spares = None, [], []
        for k, a in enumerate(self.arms):
            usable, spare, note = self._candidate(k, c, now)
            notes.append(f"{a.spec.name} {note}")
            spares.append(spare)
            if usable > -math.inf and (best is None or usable > best[0] + TIE):
                best = (usable, k)
        listing = ", ".join(notes)
        if best is not None:
            spare, k = best
            c.arm, c.started = k, False
            if c.why:
                reason = f"re-assigned: {c.why}; the most time to spare ({listing})"
            else:
                reason = f"assigned: the most time to spare ({listing})"
            c.why = ""
            self._decide(now, c, k, reason, spare, out)
        elif c.last_arm is not None:  # a change: its first decision, or freed from an arm
            if c.why:
                reason = f"unassigned: {c.why}; no other arm has time to spare ({listing})"
            else:
                reason = f"unassigned: no arm has time to spare ({listing})"
            c.why = ""
            known = [s for s in spares if not math.isnan(s)]
            self._decide(now, c, None, reason, max(known) if known else math.nan, out)

    def _forget(self, now: float) -> None:
        """Crops not seen for `forget_after` s that no arm works on and that are past every arm's stretch (or in
        none) are dropped: the memory stays bounded."""
        working = {a.crop for a in self.arms if a.state in ACTIVE_STATES}
        for cid in [cid for cid, c in self.crops.items() if now - c.seen > self.cfg.forget_after]:
            if cid in working:
                continue
            c = self.crops[cid]
            exits = [self._times(c, k, now) for k in range(len(self.arms))]
            if all(e is None or e[1] < now for e in exits):
                del self.crops[cid]
