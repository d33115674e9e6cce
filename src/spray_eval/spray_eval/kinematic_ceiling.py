"""How many leaves of a row one arm (or several) could spray at all, whatever its controller: a kinematic
estimate. No ROS.

Along the row the task is one-dimensional. Leaf j passes the arm's reachable stretch [x_min, x_max] of base_link x
at the platform speed v; to spray it the nozzle must move with it for the whole spray (duration T), inside the
stretch. Between two sprays (leaf i, then leaf j a distance D further up the row) the nozzle makes, in the leaves'
frame, a rest-to-rest move of D: with acceleration a and a speed bound V + v relative to the leaves (V over the
ground) it takes

    t(D) = 2 √(D / a)                 if √(D a) ≤ V + v
           D / (V + v) + (V + v) / a  otherwise.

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
