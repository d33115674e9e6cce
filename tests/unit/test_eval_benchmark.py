"""The spray benchmark (spray_eval.benchmark): a small cell through its main entry, and its argument checks."""

import csv
import json
import re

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
        ["--bands", "0.25-0.30", "--runs", "1", "--leaves", "3", "--out", str(out), "--jobs", "2", "--seed", "3"]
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
        assert (_pct(cols[5]), _pct(cols[6])) == {"baseline": (50.2, 49.8), "potential_field": (80.3, 19.7)}[m]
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
