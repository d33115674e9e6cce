"""How many leaves of a row one arm (or several) could spray at all, whatever its controller: a kinematic
estimate. No ROS.

Along the row the task is one-dimensional. Leaf j passes the arm's reachable stretch [x_min, x_max] of base_link x
at the platform speed v; to spray it the nozzle must move with it for the whole spray (duration T), inside the
stretch. Between two sprays (leaf i, then leaf j a distance D further up the row) the nozzle makes, in the leaves'
frame, a rest-to-rest move of D: with acceleration a and a speed bound V + v relative to the leaves (V over the
ground) it takes

    t(D) = 2 √(D / a)                 if √(D a) ≤ V + v
           D / (V + v) + (V + v) / a  otherwise.

With the joints' own capacity (`LineCapacity`, `MoveTimes`; the benchmark's ceiling, `benchmark.run_ceiling`
with `joints`): a and the speed bound are not constants but what the joints' limits (QD_MAX, QDD_MAX) allow the
nozzle on the row's line of spray poses where it is and at the speed it moves (1.3 m/s² from rest at the line's
ends, up to 2.3 in its middle), so a move depends on where the last spray ended, not only on D: the time-optimal
move in the phase plane (full acceleration, then full braking). The room before and after a spray is then taken
from the line's reachable ends, where the nozzle can wait at rest, not from the tracking window's (where it can
follow the leaf at speed): 34 mm more stretch at each end at 0.45 m/s. The constant-a model above is the special
case of a constant capacity (unit-tested: the same move times and stretch).

The greedy schedule sprays each leaf as early as it can: when it enters the stretch or when the move from the
previous sprayed leaf ends (plus `settle` s to converge), and skips it when the spray would not end inside the
stretch. The ceiling is the best schedule of all (`optimal_assignment`: every choice of the leaves to spray,
searched, each sprayed as early as it can be); with `settle` = 0 it is a perfect controller on a perfect arm, a
ceiling for the benchmark's effective rate. With one arm on the benchmark's rows the greedy schedule is as good
(the same counts at every band, with and without the jolts); with two arms and the jolts the best schedule sprays
a few more (89 -> 92 % at 400-500 mm/s, RESULTS.md §12). Used by `scripts/kinematic_ceiling.py` with the arm's
limits (spray_core.arm_model) and the benchmark's rows.

Several arms (`greedy_assignment`, issue 20): each mounted with its own stretch (`arms_in_a_line`: one behind the
other, the stretches apart, so no two arms ever work the same part of the row); each leaf goes to the arm that can
spray it with the most time to spare, each arm scheduled as the one-arm greedy. The assignment rule of the online
crop scheduler (which cannot foresee the jolts): the functions live in spray_planner/crop_scheduler.py (the node
packages cannot import spray_eval, which is above them) and are imported here under their names.

Where a spray can be (`spray_stretch`): the stretch is where the nozzle reaches the leaf's spray pose with every
joint inside its range; a spray also needs (i) the joints to follow the leaf at the platform's speed for the
whole spray (`ArmOnRobot.tracking_window`: at 700-800 mm/s this arm's joints cannot, anywhere, for a 0.5 s spray)
and (ii) room to get up to the leaf's speed before it and to stop after it. (ii) is exact for any controller: at
a spray's start the nozzle moves at -v along x; with |x''| <= a its velocity σ earlier was at most -v + aσ, so
v/a earlier it was at least v²/(2a) further forward. Inside the stretch [x_min, x_max] a spray therefore starts
at x <= x_max - v²/(2a) and, by the same argument forward in time (the nozzle has to stop), ends at
x >= x_min + v²/(2a): 56 mm at each end at 0.45 m/s and 1.8 m/s², 156 mm at 0.75 m/s.

With the platform's jolts (`jolt_free_start`): a jolt (a raised-cosine bump of heave, pitch and roll over T s,
spray_sim.platform) moves the spray's spot across the leaf (the spray is the nozzle's axis, rigid on the platform:
the spot moves about as the platform's point at the leaf's height does) and the nozzle up or down as its own point
does (`jolt_offsets`); an arm with acceleration a can follow at most a·T²/(2π²) of a bump of length T (the peak
acceleration of the bump is 2π²·amplitude/T²), so what is left beyond the spray's tolerances (0.1 d across, 5 % of
the nozzle height h up) spoils a spray that overlaps it. A perfect controller then sprays after it (and its
settling): a ceiling with jolts (the followable share is an estimate, not a bound). The pivot is base_link's
origin, as the simulator's platform turns: an arm 0.475 m from it (robot_two_arms.yaml) rises and falls
0.475·sin(2°) = 17 mm with a 2° pitch, the one-arm robot's above it not at all; across, a pitch or a roll moves
the spot by the leaf's height times its sine (0.1 m·sin(2°) = 3.5 mm), where the nozzle itself moves by its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_planner.crop_scheduler import (
    ArmAlongRow,
    arms_in_a_line,
    check_layout,
    greedy_assignment,
    greedy_sprays,
    rest_to_rest_time,
    spray_slot,
)

__all__ = [
    "ArmAlongRow",
    "LineCapacity",
    "MoveTimes",
    "arms_in_a_line",
    "greedy_assignment",
    "greedy_sprays",
    "jolt_free_start",
    "jolt_offsets",
    "optimal_assignment",
    "rest_to_rest_time",
    "spoiling_jolts",
    "spray_stretch",
]

HORIZONTAL_TOLERANCE = 0.1  # of the leaf's diameter d (spray_eval.metrics)
HEIGHT_TOLERANCE = 0.05  # of the nozzle's height above the leaf h


def optimal_assignment(
    leaf_x, platform_speed: float, arms, spray: float = 0.5, settle: float = 0.0, available=None
) -> list[tuple[int, int]]:
    """(leaf index, arm index) of the most leaves any schedule sprays: every choice of an arm (or none) per leaf,
    searched depth first with the greedy schedule's count as the first bound, each arm's leaves taken in the
    order of the row as early as they can be (`spray_slot`, as `greedy_assignment`: for a given set of leaves the
    earliest start of each is the best, since every later start only waits longer). Exponential in the worst case;
    the benchmark's rows of 10 leaves take milliseconds. With one arm on the benchmark's rows it sprays as many as
    the greedy schedule; with two arms and the platform's jolts more (a leaf given to the arm whose spray of it a
    jolt spoils, which the greedy rule cannot foresee: RESULTS.md §12)."""
    arms = list(arms)
    v = check_layout(platform_speed, arms)
    order = [int(i) for i in np.argsort(leaf_x)]
    xs = [float(x) for x in np.asarray(leaf_x, dtype=float)[order]]
    best = greedy_assignment(leaf_x, platform_speed, arms, spray, settle, available)

    def search(k: int, last: list, chosen: list) -> None:
        nonlocal best
        if len(chosen) + len(xs) - k <= len(best):
            return  # even every leaf left would not beat the best
        if k == len(xs):
            best = list(chosen)
            return
        for a, arm in enumerate(arms):
            start, spare = spray_slot(arm, xs[k], last[a], v, spray, settle, available, a, order[k])
            if spare >= 0.0:
                search(k + 1, [*last[:a], (xs[k], start), *last[a + 1 :]], [*chosen, (order[k], a)])
        search(k + 1, last, chosen)  # or no arm sprays it

    search(0, [None] * len(arms), [])
    return best


def spray_stretch(window, speed: float, accel: float):
    """(x_min, x_max) where a spray of a leaf passing at `speed` can start and end inside `window` (base_link x, the
    stretch the joints reach and follow it over): each end moved in by the speed²/(2·accel) the nozzle needs to get
    up to the leaf's speed before the spray and to stop after it (module docstring); None if nothing is left."""
    if window is None:
        return None
    if not accel > 0 or not speed >= 0:
        raise ValueError(f"need a positive acceleration and a speed >= 0, got {accel}, {speed}")
    room = speed**2 / (2.0 * accel)
    lo, hi = float(window[0]) + room, float(window[1]) - room
    return (lo, hi) if hi > lo else None


def jolt_offsets(jolt, leaf, height: float) -> tuple[float, float]:
    """(across, up) m at the peak of `jolt`, with the arm holding still on the platform: how far the spray's spot
    moves over a leaf at `leaf` (base_link x, y, z) and the nozzle `height` above it moves up or down. The spray is
    the nozzle's axis, rigid on the platform (straight down when level): its spot is where the tilted axis from the
    moved nozzle meets the leaf's plane, close to where the platform's point at the leaf's height goes; the height
    is the nozzle's own z (spray_sim.world.spray_truth). Checked against the simulator's geometry in the unit
    tests."""
    x, y, z = (float(v) for v in leaf)
    cp, sp, cr, sr = np.cos(jolt.pitch), np.sin(jolt.pitch), np.cos(jolt.roll), np.sin(jolt.roll)
    R = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])  # Ry(pitch) Rx(roll)
    nozzle = R @ np.array([x, y, z + height]) + np.array([0.0, 0.0, jolt.dz])  # then the heave
    axis = -R[:, 2]
    spot = nozzle + (z - nozzle[2]) / axis[2] * axis
    return float(np.hypot(spot[0] - x, spot[1] - y)), float(nozzle[2] - (z + height))


def spoiling_jolts(jolts, leaf, diameter: float, height: float, accel: float) -> list[tuple[float, float]]:
    """(start, end) s of each jolt that spoils a spray of a leaf of `diameter` at `leaf` (base_link x, y, z: where
    the arm sprays it on the platform) with the nozzle `height` above it: the peak offsets of `jolt_offsets`, less
    what an arm with `accel` m/s² can follow of a bump (a·T²/(2π²)), beyond 0.1 d across or 5 % h up."""
    out = []
    for j in jolts:
        across, up = jolt_offsets(j, leaf, height)
        follow = accel * j.duration**2 / (2.0 * np.pi**2)
        if max(0.0, across - follow) > HORIZONTAL_TOLERANCE * diameter or max(0.0, abs(up) - follow) > (
            HEIGHT_TOLERANCE * height
        ):
            out.append((float(j.t0), float(j.t0 + j.duration)))
    return out


def jolt_free_start(start: float, spray: float, blocked, settle: float = 0.0) -> float:
    """The earliest t >= start with [t, t + spray] clear of every (start, end) interval in `blocked`, each restart
    `settle` s after the interval it waited out (the controller converges again after the jolt): what a controller
    that restarts the spray a jolt spoilt can do, and no better with foresight (the spray is lost either way)."""
    t = float(start)
    moved = True
    while moved:
        moved = False
        for a, b in blocked:
            if a < t + spray and t < b + settle:
                t, moved = b + settle, True
    return t


# ------------------------------------------------------------------ what the joints allow along the row


@dataclass(frozen=True)
class LineCapacity:
    """What the joints allow the nozzle on one line of the row (base_link x at a leaf's y and spray height z, the
    tool's yaw held): the joints q(x) by the inverse kinematics on a grid over the line's reachable window, and
    their derivatives q'(x), q''(x) by finite differences. Moving along the line at u = ẋ with ẍ = a, joint i moves
    at q_i' u and accelerates at q_i' a + q_i'' u², so |q_i' u| ≤ QD_MAX_i and |q_i' a + q_i'' u²| ≤ QDD_MAX_i
    bound u and a at every (x, u) (`bounds`): 1.3 m/s² from rest at the window's ends, up to 2.3 in between, and
    at speed more one way than the other (the u² term), where the waist's limit at the row's distance gives a
    constant 1.8 m/s² (`benchmark._arm_along_row`)."""

    x: np.ndarray  # (n,) base_link x, m
    dq: np.ndarray  # (n, joints) dq/dx, rad/m
    ddq: np.ndarray  # (n, joints) d²q/dx², rad/m²
    qd_max: np.ndarray  # (joints,) rad/s
    qdd_max: np.ndarray  # (joints,) rad/s²

    @classmethod
    def of_line(cls, robot_arm, y: float, z: float, yaw: float, margin: float, step: float = 0.002) -> LineCapacity:
        """The capacity of `robot_arm` (spray_planner.arm_bridge.ArmOnRobot) on the line (x, y, z) of base_link,
        over its reachable window with the joints `margin` inside their ranges; ValueError if it has none."""
        from spray_core import transforms as tf
        from spray_core.arm_model import QD_MAX, QDD_MAX

        window = robot_arm.reachable_window(y, z, yaw, margin)
        if window is None or window[1] - window[0] < 10 * step:
            raise ValueError(f"the line y={y:.3f}, z={z:.3f} m has no reachable window")
        xs = np.arange(window[0], window[1] + 0.5 * step, step)
        points = np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, z)])
        q = np.unwrap(robot_arm.arm.inverse_kinematics_many(tf.apply(robot_arm.arm_from_base, points), yaw), axis=0)
        if np.isnan(q).any():
            raise ValueError(f"the line y={y:.3f}, z={z:.3f} m is out of reach inside its window")
        dq = np.gradient(q, xs, axis=0)
        return cls(xs, dq, np.gradient(dq, xs, axis=0), np.asarray(QD_MAX, float), np.asarray(QDD_MAX, float))

    def bounds(self, x, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, u_max) at base_link x moving at u (arrays of one shape): the accelerations ẍ in [lo, hi] every
        joint allows there at that speed, and the speed |u| ≤ u_max its velocity limits allow; off the grid lo =
        inf, hi = -inf, u_max = 0 (nowhere to go)."""
        x, u = np.broadcast_arrays(np.asarray(x, float), np.asarray(u, float))
        # linear interpolation on the uniform grid, every joint at once (np.interp per joint was the cost)
        at = np.clip((x - self.x[0]) / (self.x[1] - self.x[0]), 0.0, self.x.size - 1.0)
        i = np.minimum(at.astype(int), self.x.size - 2)
        f = (at - i)[..., None]
        d1 = self.dq[i] * (1.0 - f) + self.dq[i + 1] * f
        d2 = self.ddq[i] * (1.0 - f) + self.ddq[i + 1] * f
        centripetal = d2 * (u**2)[..., None]
        with np.errstate(divide="ignore", invalid="ignore"):
            a1, a2 = (-self.qdd_max - centripetal) / d1, (self.qdd_max - centripetal) / d1
            u_max = np.min(self.qd_max / np.abs(d1), axis=-1)
        lo, hi = np.max(np.minimum(a1, a2), axis=-1), np.min(np.maximum(a1, a2), axis=-1)
        off = (x < self.x[0]) | (x > self.x[-1])
        return np.where(off, np.inf, lo), np.where(off, -np.inf, hi), np.where(off, 0.0, u_max)

    def stretch(self, window, speed: float, dt: float = 0.001):
        """`spray_stretch` with these joints: (x_min, x_max) inside `window` where a spray at `speed` can start
        and end, with room to get up to the leaf's speed before it and to stop after it. A spray starts no further
        forward than where the nozzle, from rest at the line's front end, gets to -speed at full braking; it ends
        no further back than where, at full braking, it comes to rest at the rear end. None if nothing is left."""
        if window is None:
            return None
        front = self._from_rest(self.x[-1], -1.0, speed, dt)
        rear = self._from_rest(self.x[0], +1.0, speed, dt)
        if not (np.isfinite(front) and np.isfinite(rear)):
            return None
        lo, hi = max(float(window[0]), rear), min(float(window[1]), front)
        return (lo, hi) if hi > lo else None

    def _from_rest(self, x: float, sign: float, speed: float, dt: float) -> float:
        """Where the nozzle moving backwards (u < 0) at `speed` is that comes to rest at x at full braking: forward
        in time from rest at x (sign -1, the front end: accelerating backwards at `lo`) or backward in time from
        rest at x (sign +1, the rear end: braking at `hi`); nan if the joints cannot."""
        u = 0.0
        for _ in range(int(5.0 / dt)):
            lo, hi, u_max = self.bounds(x, u)
            a = float(lo if sign < 0 else hi)
            if not np.isfinite(a) or (a >= 0 if sign < 0 else a <= 0):
                return float("nan")  # off the line, or the joints cannot brake there
            # no faster than the joints' speed limits allow where the nozzle is (near the ends, less than `speed`)
            u_next = max(u + a * dt if sign < 0 else u - a * dt, -float(u_max))
            if u_next <= -speed:
                f = (u + speed) / (u - u_next)
                return x + 0.5 * (u - speed) * f * dt * (1.0 if sign < 0 else -1.0)
            x += 0.5 * (u + u_next) * dt * (1.0 if sign < 0 else -1.0)
            u = u_next
        return float("nan")


class MoveTimes:
    """The shortest move of the nozzle between two sprays on a line whose joints' capacity is `capacity`, for the
    platform at `speed`: from a spray's end at x (the nozzle moving at -speed with its leaf) to the next leaf, a
    distance D further up the row, met at -speed. In the leaves' frame a rest-to-rest move of D, as
    `rest_to_rest_time`, but with the acceleration and speed the joints allow where the nozzle is and at the speed it
    moves (`LineCapacity.bounds`), which depend on the spray's end x and not only on D.

    Time-optimal in the phase plane of x (time-invariant: the bounds depend on the state only): full acceleration
    forward (ẍ = hi) for τ, then full braking (ẍ = lo) until back at -speed, each speed within u_max; D grows with
    τ. Tabulated over the spray ends `starts` (the line's grid every `start_step` m) and τ (every `dt`); a move that
    leaves the line (braked out at its rear end, or overshooting its front end) is none, so each start keeps runs
    of feasible τ; `__call__` interpolates within a run. A leaf further than the longest move, when the longer ones
    overshoot the front, is met at that move's time (the nozzle waits at the front for it: the caller's start
    also waits for the leaf's entry into the stretch)."""

    def __init__(
        self, capacity: LineCapacity, speed: float, start_step: float = 0.02, dt: float = 0.005, horizon: float = 1.0
    ):
        if not speed > 0:
            raise ValueError(f"need a platform speed > 0, got {speed}")
        self.speed = v = float(speed)
        self.starts = np.arange(capacity.x[0], capacity.x[-1] + 1e-9, start_step)
        n_tau = int(horizon / dt) + 1
        # phase 1: full acceleration from every start, sampled every dt
        x = self.starts.copy()
        u = np.full_like(x, -v)
        y = np.zeros_like(x)  # the leaves' frame: distance gained on the leaf
        ok = np.ones(x.shape, bool)
        xs, us, ys, oks = [], [], [], []
        for _ in range(n_tau):
            xs.append(x.copy()), us.append(u.copy()), ys.append(y.copy()), oks.append(ok.copy())
            lo, hi, u_max = capacity.bounds(x, u)
            ok &= np.isfinite(hi) & (hi >= lo)
            u_next = np.minimum(u + np.where(ok, hi, 0.0) * dt, u_max)
            x = x + 0.5 * (u + u_next) * dt
            y = y + (0.5 * (u + u_next) + v) * dt
            u = u_next
        X, U, Y, OK = (np.stack(a, axis=1) for a in (xs, us, ys, oks))  # (starts, tau)
        T = np.broadcast_to(np.arange(n_tau) * dt, X.shape).copy()
        # phase 2: full braking from every sample until back at -speed
        done = U <= -v
        for _ in range(int(3.0 / dt)):
            active = ~done & OK
            if not active.any():
                break
            lo, hi, u_max = capacity.bounds(X, U)
            OK &= ~active | (np.isfinite(lo) & (hi >= lo) & (lo < 0))  # lo >= 0: the joints cannot brake there
            active &= OK
            U_next = np.maximum(U + np.where(active, lo, 0.0) * dt, -u_max)
            crossing = active & (U_next <= -v)
            f = np.where(crossing, (U + v) / np.maximum(U - U_next, 1e-12), 1.0)  # the part of the step to -v
            step = np.where(active, f * dt, 0.0)
            U_end = np.where(crossing, -v, np.where(active, U_next, U))
            X = X + 0.5 * (U + U_end) * step
            Y = Y + (0.5 * (U + U_end) + v) * step
            T = T + step
            U = U_end
            done |= crossing
        OK &= done
        front = X > capacity.x[-1]  # of a failed move: it overshot the front end (not out at the rear)
        # each start's feasible moves, as runs of consecutive τ (D grows with τ): a move of the wrong length
        # brakes the nozzle out of the line at its rear end (it was still going backwards) or overshoots its front
        # end; no move reaches a distance between two runs or short of the first
        self.moves = []  # per start: [(distance, duration) of each run of feasible τ]
        self.waits = []  # per start: whether the moves after its last run overshoot the front end
        for k in range(len(self.starts)):
            edges = np.flatnonzero(np.diff(np.concatenate([[0], OK[k].astype(np.int8), [0]])))
            self.moves.append(
                [(np.maximum.accumulate(Y[k, a:b]), T[k, a:b]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
            )
            self.waits.append(bool(edges.size) and (edges[-1] == n_tau or bool(front[k, edges[-1]])))

    def __call__(self, x_from: float, distance: float) -> float:
        """Seconds from a spray's end at base_link x `x_from` until the nozzle is over a leaf `distance` m further up
        the row, at its speed (interpolated between the two tabulated starts around x_from)."""
        if distance <= 0:
            return 0.0
        i = float(np.interp(x_from, self.starts, np.arange(len(self.starts))))
        k0 = int(np.floor(i))
        k1 = min(k0 + 1, len(self.starts) - 1)
        t0, t1 = (self._time(k, distance) for k in (k0, k1))
        if not (np.isfinite(t0) and np.isfinite(t1)):
            return float("inf")  # no move from one of the two: none between them either, to be safe
        return t0 + (i - k0) * (t1 - t0)

    def _time(self, k: int, distance: float) -> float:
        for d, t in self.moves[k]:
            if distance < d[0] - 1e-9:
                return float("inf")  # short of this run, past the last: no move of this start's meets it
            if distance <= d[-1]:
                return float(np.interp(distance, d, t))
        # further than every move, if the longer ones overshoot the front end: the nozzle is at the front first
        # and waits for the leaf's entry
        return float(self.moves[k][-1][1][-1]) if self.waits[k] else float("inf")
