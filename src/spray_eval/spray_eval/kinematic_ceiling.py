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
assignment rule of the online crop scheduler: the functions live in spray_planner/crop_scheduler.py (the node
packages cannot import spray_eval, which is above them) and are imported here under their names.
"""

from spray_planner.crop_scheduler import (
    ArmAlongRow,
    arms_in_a_line,
    greedy_assignment,
    greedy_sprays,
    rest_to_rest_time,
)

__all__ = ["ArmAlongRow", "arms_in_a_line", "greedy_assignment", "greedy_sprays", "rest_to_rest_time"]
