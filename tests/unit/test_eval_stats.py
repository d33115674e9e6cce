"""The benchmark's intervals against published values and analytic cases."""

import math

import pytest

from spray_eval.stats import PairedDifference, paired_difference, wilson_interval


def test_wilson_interval_against_published_values():
    # Newcombe (1998), Table I: 81/263 -> 0.2553-0.3662; 15/148 -> 0.0624-0.1605; 0/10 -> 0-0.2775
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=5e-5)
    assert wilson_interval(15, 148) == pytest.approx((0.0624, 0.1605), abs=5e-5)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=5e-5)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(1 - 0.2775, abs=5e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_paired_difference_counts_the_discordant_leaves_only():
    a = {(1, 0): True, (1, 1): True, (1, 2): False, (2, 0): True, (3, 0): True}
    b = {(1, 0): True, (1, 1): False, (1, 2): True, (2, 0): False}
    d = paired_difference(a, b)
    assert (d.n, d.a_only, d.b_only) == (4, 2, 1)  # (3, 0) is not in both
    assert d.difference == pytest.approx(0.25)


def test_paired_interval_is_symmetric_and_covers_zero_for_balanced_discordance():
    lo, hi = PairedDifference(100, 5, 5).interval()
    assert lo == pytest.approx(-hi) and lo < 0 < hi
    lo, hi = PairedDifference(100, 30, 0).interval()  # A wins 30 pairs, loses none: clearly positive
    assert lo > 0.15 and hi < 0.45
    # the analytic Wald case without the adjustment's effect at large n: n=10000, b=1000, c=500
    lo, hi = PairedDifference(10000, 1000, 500).interval()
    se = math.sqrt(1500 - 500**2 / 10000) / 10000
    assert (lo + hi) / 2 == pytest.approx(0.05, abs=1e-3) and hi - lo == pytest.approx(2 * 1.96 * se, rel=0.01)
