"""The spray benchmark (spray_eval.benchmark): a small cell through its main entry, and its argument checks."""

import csv
import json
import re

import numpy as np
import pytest

from spray_eval import benchmark


def test_parse_bands():
    assert benchmark.parse_bands("0.10-0.15, 0.25-0.30") == [(0.10, 0.15), (0.25, 0.30)]
    for bad in ("0.10", "0.15-0.10", "100-150", "0.1-0.2,,0.3-0.4", "a-b", "0.1-0.2,0.1-0.2", ""):
        with pytest.raises(ValueError):
            benchmark.parse_bands(bad)


def test_seeds_are_reproducible_independent_and_shared_by_methods():
    a = benchmark.run_seed(0, (0.10, 0.15), 3)
    assert a == benchmark.run_seed(0, (0.10, 0.15), 3)
    others = {
        benchmark.run_seed(0, (0.10, 0.15), 4),
        benchmark.run_seed(0, (0.25, 0.30), 3),
        benchmark.run_seed(1, (0.10, 0.15), 3),
    }
    assert a not in others and len(others) == 3
    specs = benchmark.make_specs(list(benchmark.METHODS), [(0.25, 0.30), (0.70, 0.80)], 3, 4, 7)
    assert len(specs) == 2 * 2 * 3
    by_run = {}
    for s in specs:
        by_run.setdefault((s.band, s.run), set()).add((s.seed, s.speed))
        assert s.band[0] <= s.speed <= s.band[1]
    assert all(len(v) == 1 for v in by_run.values())  # both methods: the same seed and speed
    # a band's seeds do not depend on the other bands requested
    alone = benchmark.make_specs(["baseline"], [(0.70, 0.80)], 3, 4, 7)
    assert [s.seed for s in alone] == [s.seed for s in specs if s.band == (0.70, 0.80) and s.method == "baseline"]


def test_converge_times_and_reason_categories():
    events = [
        (1.0, "PREPOSITION", 1, 4, ""),
        (2.0, "TARGET", 1, 4, ""),
        (2.2, "PREPOSITION", 1, 4, "lost"),
        (2.5, "TARGET", 1, 4, ""),
        (3.25, "SPRAY", 1, 4, ""),
        (3.75, "RELEASE", 1, 4, ""),
        (4.0, "TARGET", 2, 5, ""),
        (5.0, "ABORT", 2, 5, "timeout"),
    ]
    assert benchmark.converge_times(events) == {4: pytest.approx(0.75)}
    assert benchmark.reason_category("aborted: lost target") == "lost target"
    assert benchmark.reason_category("spot off the centroid (0.13 d)") == "off centroid"
    assert benchmark.reason_category("nozzle height off (6.1% of h)") == "height"
    assert benchmark.reason_category("") == ""


def test_whole_view_times_start_at_the_first_s_star_of_the_last_target():
    events = [
        (2.0, "TARGET", 1, 4, ""),
        (2.2, "PREPOSITION", 1, 4, "lost"),
        (2.5, "TARGET", 1, 4, ""),
        (3.25, "SPRAY", 1, 4, ""),
        (4.0, "TARGET", 2, 5, ""),
        (5.0, "ABORT", 2, 5, "timeout"),
    ]
    # (t, state, leaf, x, y, x*, y*): frames with the leaf wholly in view
    path = [(2.1, "TARGET", 4, 0, 0, 0, 0), (2.6, "TARGET", 4, 300, 200, 330, 240), (2.9, "TARGET", 4, 0, 0, 0, 0)]
    path += [(3.3, "SPRAY", 4, 0, 0, 0, 0), (4.1, "TARGET", 5, 0, 0, 0, 0)]
    # leaf 4: from 2.6 (the first whole view of its last TARGET, not 2.1 before it was lost), 50 px from s* then;
    # leaf 5 never sprayed
    assert benchmark.whole_view_times(events, path) == {4: (pytest.approx(0.65), pytest.approx(50.0))}


def test_the_braking_bound_is_the_time_of_a_full_stop_over_the_distance():
    # 50 px at 0.126 m depth with f = 566 px: 11.1 mm; braking from √(2 a e) at 1.8 m/s² to rest takes √(2e/a)
    e = 50 * 0.126 / 566
    t = benchmark.braking_bound(50.0, 0.126, 566.0, 1.8)
    assert t == pytest.approx(np.sqrt(2 * e / 1.8))
    # by integration: v(0) = a t, decelerating at a, covers e exactly when it stops
    dt, v, x = 1e-6, 1.8 * t, 0.0
    while v > 0:
        x, v = x + v * dt, v - 1.8 * dt
    assert x == pytest.approx(e, rel=1e-3)


def _row(condition, run, effective, band="0.10-0.15"):
    return {
        "method": "potential_field",
        "condition": condition,
        "band": band,
        "run": run,
        "speed": 0.12,
        "effective": effective,
        "horizontal": 0.05 if effective else float("nan"),
        "height": 0.01 if effective else float("nan"),
        "converge_time": 0.4,
        "category": "" if effective else "off centroid",
    }


def test_robustness_compares_each_condition_with_the_default_on_the_same_runs():
    rows = [_row("default", run, eff) for run, eff in ((0, 1), (0, 1), (1, 1), (1, 0), (2, 0), (2, 0))]
    rows += [_row("harsh jolts", run, eff) for run, eff in ((0, 1), (0, 0), (1, 0), (1, 0))]
    (c,) = benchmark.robustness_cells(rows, "potential_field", ["harsh jolts"], [(0.10, 0.15)], condition_runs=2)
    # the default's runs 0 and 1 only (run 2 has no counterpart): 3 of 4 against 1 of 4
    assert (c["default_effective"], c["default_leaves"], c["effective"], c["leaves"]) == (3, 4, 1, 4)
    assert c["points_lost"] == pytest.approx(50.0)
    assert c["reasons"] == {"off centroid": 3}
    md = benchmark.robustness_markdown([c], {"robustness_method": "potential_field", "condition_runs": 2, "leaves": 2})
    assert "| 100–150 | harsh jolts | 1/4 | 25.0 % | 75.0 % | +50.0 | – | – |" in md  # no run results: no ceiling


def test_robustness_says_what_a_perfect_controller_loses_through_the_same_jolts():
    rows = [_row("default", run, 1) for run in (0, 0, 1, 1)] + [_row("harsh jolts", run, 0) for run in (0, 0, 1, 1)]

    def result(condition, run, settled):
        spec = {"method": "potential_field", "band": (0.10, 0.15), "condition": condition, "run": run}
        return {"spec": spec, "ceiling_jolts": {0.0: 2, 0.2: settled, 0.4: 0}}

    results = [result("default", 0, 2), result("default", 1, 2), result("default", 2, 0)]  # run 2: not compared
    results += [result("harsh jolts", 0, 1), result("harsh jolts", 1, 2)]
    (c,) = benchmark.robustness_cells(
        rows, "potential_field", ["harsh jolts"], [(0.10, 0.15)], condition_runs=2, results=results
    )
    # the 0.2 s ceiling: 4 of 4 leaves on the default's runs 0 and 1, 3 of 4 under the condition: 25 of the 100
    # points lost are beyond any controller
    assert (c["ceiling_jolts"], c["default_ceiling_jolts"]) == (3, 4)
    assert c["points_lost"] == pytest.approx(100.0) and c["ceiling_points_lost"] == pytest.approx(25.0)
    md = benchmark.robustness_markdown([c], {"robustness_method": "potential_field", "condition_runs": 2, "leaves": 2})
    assert "| 100–150 | harsh jolts | 0/4 | 0.0 % | 100.0 % | +100.0 | 3/4 / 4/4 | +25.0 |" in md


def test_the_ceiling_of_a_cell_is_the_sum_of_its_runs_and_bounds_the_efficiency():
    rows = [_row("default", 0, 1), _row("default", 0, 1), _row("default", 1, 0), _row("default", 1, 1)]
    results = [
        {"spec": {"method": "potential_field", "band": (0.10, 0.15), "condition": "default"}, "ceiling": {0.0: 2}},
        {"spec": {"method": "potential_field", "band": (0.10, 0.15), "condition": "default"}, "ceiling": {0.0: 1}},
    ]
    (c,) = benchmark.summarize_cells(rows, ["potential_field"], [(0.10, 0.15)], results)
    assert (c["effective"], c["ceiling"]) == (3, 3)
    assert c["ceiling_rate"] == pytest.approx(75.0) and c["efficiency"] == pytest.approx(1.0)


@pytest.mark.slow  # builds the runs' rows (no closed loop)
def test_run_ceiling_counts_the_leaves_a_perfect_controller_sprays_on_the_run_s_own_row():
    """The ceiling of a run is the greedy schedule on its own leaves: all of them at a crawl, fewer as the
    platform speeds up, and fewer still with time to converge; a condition's leaves are its own."""
    slow = benchmark.make_specs(["potential_field"], [(0.10, 0.15)], 1, 6, 0, trace=False)[0]
    fast = benchmark.make_specs(["potential_field"], [(0.70, 0.80)], 1, 6, 0, trace=False)[0]
    c_slow, c_fast = benchmark.run_ceiling(slow), benchmark.run_ceiling(fast)
    assert c_slow[0.0] == 6
    assert c_fast[0.0] < 6 and c_fast[0.4] <= c_fast[0.2] <= c_fast[0.0]
    assert c_fast[0.0] == 0  # at 700-800 mm/s the joints cannot follow a leaf for a whole spray anywhere
    small = benchmark.replace(slow, condition="small leaves", extra_scenario=benchmark.CONDITIONS["small leaves"][0])
    diameters = [d for *_, d in benchmark._leaf_geometry(small)]
    assert len(diameters) == 6 and all(0.020 <= d <= 0.035 for d in diameters)


def test_malformed_bands_fail_clearly(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        benchmark.main(["--bands", "100-150", "--out", str(tmp_path / "b")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--bands" in err and "100-150" in err and "m/s" in err
    assert not (tmp_path / "b").exists()


def _pct(text):
    return float(text.strip().rstrip("%").strip())


@pytest.mark.slow  # a closed-loop run
def test_small_cell_writes_a_consistent_table(tmp_path, capsys):
    out = tmp_path / "bench"
    rc = benchmark.main(
        [
            *("--bands", "0.25-0.30", "--runs", "1", "--leaves", "3", "--out", str(out), "--jobs", "2", "--seed", "3"),
            *("--conditions", ""),
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert printed.count("effective, sim") == 2  # one progress line per run

    with open(out / "leaves.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 3  # one row per leaf per method
    assert {r["method"] for r in rows} == set(benchmark.METHODS)
    for m in benchmark.METHODS:
        assert sorted(int(r["leaf_id"]) for r in rows if r["method"] == m) == [0, 1, 2]
    assert len({(r["seed"], r["speed"]) for r in rows}) == 1  # both methods saw the same row at the same speed
    assert 0.25 <= float(rows[0]["speed"]) <= 0.30
    for r in rows:
        assert r["effective"] in ("0", "1")
        # an ineffective leaf always says why; an effective one was sprayed within the tolerances
        if r["effective"] == "1":
            assert r["reason"] == "" and float(r["horizontal"]) <= 0.10 and float(r["height"]) <= 0.05
        else:
            assert r["reason"] and r["category"]

    md = (out / "table.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    cells = {c["method"]: c for c in summary["cells"]}
    for m in benchmark.METHODS:
        name = benchmark.METHOD_LABELS[m]
        mine = [r for r in rows if r["method"] == m]
        eff = sum(r["effective"] == "1" for r in mine)
        c = cells[m]
        assert (c["leaves"], c["effective"], c["ineffective"]) == (3, eff, 3 - eff)
        assert sum(c["reasons"].values()) == 3 - eff
        line = next(ln for ln in md.splitlines() if ln.startswith(f"| 250–300 | {name} | ") and "/3 |" in ln)
        cols = [x.strip() for x in line.strip("|").split("|")]
        assert cols[2] == f"{eff}/3"
        assert _pct(cols[3]) == pytest.approx(100 * eff / 3, abs=0.05)
        assert _pct(cols[3]) + _pct(cols[4]) == pytest.approx(100.0, abs=0.05)
        # the ceiling is the run's own (the same row for both methods), the efficiency effective / ceiling
        ceiling = summary["cells"][0]["ceiling"]
        assert c["ceiling"] == ceiling and 0 <= ceiling <= 3
        assert _pct(cols[5]) == pytest.approx(100 * ceiling / 3, abs=0.5)
        assert float(cols[6]) == pytest.approx(eff / ceiling, abs=0.005)
        assert (_pct(cols[7]), _pct(cols[8])) == {"baseline": (50.2, 49.8), "potential_field": (80.3, 19.7)}[m]
        why = next(ln for ln in md.split("## Reasons")[1].splitlines() if ln.startswith(f"| 250–300 | {name} |"))
        counts = [int(n) for n in re.findall(r": (\d+)", why)]
        assert sum(counts) == 3 - eff
    for png in (
        "effective_rate.png",
        "trace_baseline.png",
        "trace_potential_field.png",
        "image_path_baseline.png",
        "image_path_potential_field.png",
    ):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.slow  # a closed-loop run
def test_the_traced_run_records_each_leaf_s_image_path():
    """The image-space path of a traced run: per frame the tracked leaf's centroid and s*, attributed to the
    leaves the run sprayed; the frame that starts a spray is one the task found converged (within the hurried
    tolerance of s*), and every sprayed leaf has SPRAY frames."""
    from spray_planner.spray_task import TaskConfig

    spec = benchmark.make_specs(["potential_field"], [(0.10, 0.15)], 1, 3, 3)[0]
    result = benchmark.execute(spec)
    path = result["image_path"]
    assert path
    for _t, state, leaf_id, x, y, xs, ys in path:
        assert state in ("TARGET", "SPRAY", "RELEASE") and leaf_id in (-1, 0, 1, 2)
        assert 0 <= x < 640 and 0 <= y < 480 and 0 <= xs < 640 and 0 <= ys < 480
    sprayed = {r["leaf_id"] for r in result["rows"] if r["sprays"] > 0}
    assert sprayed
    tolerance = TaskConfig().converge_px_hurried
    for lid in sprayed:
        frames = [p for p in path if p[2] == lid]
        first = next(i for i, p in enumerate(frames) if p[1] == "SPRAY")
        assert first > 0 and frames[first - 1][1] == "TARGET"  # targeted before spraying
        _, _, _, x, y, xs, ys = frames[first]
        assert max(abs(x - xs), abs(y - ys)) < tolerance
