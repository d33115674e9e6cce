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
stretch. With `settle` = 0 this is a perfect controller on a perfect arm: a ceiling for the benchmark's effective
rate (greedy is not proven optimal for every row; for the rows of the benchmark skipping a leaf it could spray
never helps, because an earlier spray leaves the arm as much time for the next one). Used by
`scripts/kinematic_ceiling.py` with the arm's limits (spray_core.arm_model) and the benchmark's rows.

Several arms (`greedy_assignment`, issue 20): each mounted with its own stretch (`arms_in_a_line`: one behind the
other, the stretches apart, so no two arms ever work the same part of the row); each leaf goes to the arm that can
spray it with the most time to spare, each arm scheduled as the one-arm greedy. A ceiling for a layout, and the
assignment rule an online crop scheduler can use.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class ArmAlongRow:
    x_min: float  # m, reachable stretch of the row in base_link x
    x_max: float
    accel: float  # m/s², along the row
    speed: float  # m/s over the ground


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
    return [replace(arm, x_min=arm.x_min - k * pitch, x_max=arm.x_max - k * pitch) for k in range(count)]


def greedy_assignment(
    leaf_x, platform_speed: float, arms, spray: float = 0.5, settle: float = 0.0
) -> list[tuple[int, int]]:
    """(leaf index, arm index) of each leaf the greedy schedule sprays with several arms, in the order of the row.

    Each leaf in turn goes to the arm that can spray it with the most time to spare (the latest end of the spray
    its stretch allows minus the end it would have), among those that can at all: each arm on its own as
    `greedy_sprays` (its stretch, its previous leaf's move and settling); a leaf no arm can spray is skipped. With
    one arm this is the one-arm greedy schedule of the module docstring."""
    arms = list(arms)
    if not platform_speed > 0 or not arms:
        raise ValueError("need a moving platform and at least one arm")
    for arm in arms:
        if not arm.accel > 0 or not arm.x_max > arm.x_min:
            raise ValueError("need a positive acceleration and a non-empty stretch for every arm")
    v = float(platform_speed)
    order = np.argsort(leaf_x)
    xs = np.asarray(leaf_x, dtype=float)[order]
    done: list[tuple[int, int]] = []
    last: list[tuple[float, float] | None] = [None] * len(arms)  # per arm: (leaf x, spray start) of its last spray
    for i, p in zip(order, xs, strict=True):
        best = None  # (spare, arm index, start)
        for a, arm in enumerate(arms):
            start = max((p - arm.x_max) / v, 0.0)
            if last[a] is not None:
                p_prev, s_prev = last[a]
                start = max(start, s_prev + spray + rest_to_rest_time(p - p_prev, arm.accel, arm.speed + v))
            start += settle
            spare = (p - arm.x_min) / v - (start + spray)  # the spray must end inside the stretch
            if spare >= 0.0 and (best is None or spare > best[0]):
                best = (spare, a, start)
        if best is not None:
            _, a, start = best
            done.append((int(i), a))
            last[a] = (p, start)
    return done
