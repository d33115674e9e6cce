"""The kinematic ceiling (spray_eval.kinematic_ceiling) on analytic cases."""

import numpy as np
import pytest

from spray_eval.kinematic_ceiling import ArmAlongRow, greedy_sprays, rest_to_rest_time


def test_rest_to_rest_time_bang_bang_and_trapezoid():
    # Bang-bang: D = 0.5 m at 2 m/s² takes 2 √(0.25) = 1 s, peak 1 m/s (below the bound).
    assert rest_to_rest_time(0.5, 2.0, 5.0) == pytest.approx(1.0)
    # Trapezoid: bound 0.5 m/s, a = 2: 0.25 s up, 0.25 s down (0.125 m), 0.375 m at 0.5 m/s (0.75 s): 1.25 s.
    assert rest_to_rest_time(0.5, 2.0, 0.5) == pytest.approx(1.25)
    assert rest_to_rest_time(0.0, 2.0, 0.5) == 0.0


def test_every_leaf_when_the_spacing_leaves_time_and_every_other_when_not():
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=2.0, speed=0.6)
    # 0.1 m/s, 0.5 m apart: 5 s per leaf, far more than 0.5 s spray + 1 s move.
    assert greedy_sprays([0.5, 1.0, 1.5, 2.0], 0.1, arm) == [0, 1, 2, 3]
    # 0.5 m/s, 0.4 m apart (0.8 s per leaf): after leaf 0 (sprayed 0.1-0.6 s) the move to leaf 1 (0.89 s) ends
    # at 1.49 s, too late for its spray to end in the stretch; the move to leaf 2 (0.8 m, 1.28 s at the 1.1 m/s
    # relative bound) lets it spray 1.88-2.38 s, ending at -0.09 m: every other leaf.
    done = greedy_sprays(np.arange(0.3, 3.0, 0.4), 0.5, arm)
    assert done[:2] == [0, 2] and all(b - a >= 2 for a, b in zip(done, done[1:], strict=False))
    # A spray longer than the stretch allows: nothing.
    assert greedy_sprays([0.5, 1.0], 0.5, arm, spray=1.1) == []


def test_settling_time_costs_leaves_and_bad_input_is_refused():
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=1.8, speed=0.6)
    xs = np.arange(0.4, 6.0, 0.5)
    assert len(greedy_sprays(xs, 0.3, arm, settle=0.6)) < len(greedy_sprays(xs, 0.3, arm))
    with pytest.raises(ValueError):
        greedy_sprays(xs, 0.0, arm)
