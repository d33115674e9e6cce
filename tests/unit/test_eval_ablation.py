"""The ablation's bookkeeping (spray_eval.ablation) on constructed run results: no closed-loop run."""

import pytest

from spray_eval import ablation as ab
from spray_eval.stats import wilson_interval


def run(variant, band, seed, effective, constraints=None):
    """One run's result as benchmark.execute returns it: one row per leaf."""
    lo, hi = map(float, band.split("-"))
    rows = [
        {"band": band, "seed": seed, "leaf_id": i, "effective": int(e), "converge_time": 0.5}
        for i, e in enumerate(effective)
    ]
    return {
        "spec": {"variant": variant, "band": [lo, hi]},
        "rows": rows,
        "constraints": constraints
        or {"fov_losses": 1, "joint_approaches": 2, "min_joint_margin": 0.05, "hard_stop_hits": 0},
    }


def test_a_cell_counts_rates_intervals_and_the_paired_difference_on_the_same_leaves():
    band = "0.25-0.30"
    ref = [run("b", band, 1, [1, 1, 0, 1]), run("b", band, 2, [1, 1, 1, 1])]
    mine = [
        run(
            "e",
            band,
            1,
            [1, 0, 1, 1],
            {"fov_losses": 3, "joint_approaches": 0, "min_joint_margin": 0.02, "hard_stop_hits": 1},
        ),
        run("e", band, 2, [0, 1, 1, 1]),
        run("e", "0.10-0.15", 2, [1, 1, 1, 1]),
    ]  # another band: not in this cell
    c = ab.cell(mine, band, ref)
    assert (c["effective"], c["leaves"]) == (6, 8) and c["rate"] == pytest.approx(0.75)
    assert c["ci"] == pytest.approx(wilson_interval(6, 8))
    assert (c["fov_losses"], c["joint_approaches"], c["min_joint_margin"], c["hard_stop_hits"]) == (4, 2, 0.02, 1)
    p = c["paired"]  # leaf (1, 1) and (2, 0) only the reference's, (1, 2) only this method's
    assert (p["n"], p["only_this"], p["only_reference"]) == (8, 1, 2) and p["difference"] == pytest.approx(-1 / 8)
    assert "paired" not in ab.cell(ref, band)


def test_the_best_gain_is_the_most_effective_and_a_tie_goes_to_the_lower():
    assert ab.best_gain({6.0: (10, 12), 10.0: (12, 12), 16.0: (11, 12)}) == 10.0
    assert ab.best_gain({6.0: (12, 12), 10.0: (12, 12)}) == 6.0


def test_the_tables_show_the_reference_without_a_difference_and_the_others_with_it():
    c_ref = {
        "effective": 23,
        "leaves": 24,
        "rate": 23 / 24,
        "ci": (0.8, 0.99),
        "converge_mean": 0.41,
        "fov_losses": 0,
        "joint_approaches": 7,
        "min_joint_margin": 0.018,
        "hard_stop_hits": 0,
    }
    c_pf = {
        **c_ref,
        "effective": 19,
        "rate": 19 / 24,
        "paired": {"difference": -4 / 24, "ci": (-0.33, 0.02), "n": 24, "only_this": 0, "only_reference": 4},
    }
    assert ab.rate_cells("baseline_ff", c_ref) == "23/24 | 96 % (80–99 %) | –"
    assert ab.rate_cells("potential_field", c_pf) == "19/24 | 79 % (80–99 %) | -17 (-33 … +2)"
    assert ab.constraint_cells(c_pf) == "0 | 7 | 0.018 | 0"


def test_bad_arguments_fail_before_anything_runs(capsys):
    with pytest.raises(SystemExit):
        ab.main(["--methods", "potential_field,pid"])
    assert "--methods must be among" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ab.main(["--methods", "potential_field"])  # the paired differences need (b)
    with pytest.raises(SystemExit):
        ab.main(["--gains", "8,-1"])
