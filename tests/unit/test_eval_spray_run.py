"""The main job's pieces that need no ROS graph: scenario overrides, the launcher overrides it builds (checked
through spray_launch's graph builder on the real graph file, evaluator node included), the printed lines and the
error plot.

Run: scripts/run.sh python -m pytest tests/unit/test_eval_spray_run.py -q
"""

from pathlib import Path

import numpy as np
import pytest

from spray_eval import spray_run
from spray_launch.graph import LaunchError, build_graph, load_graph_file

ROOT = Path(__file__).resolve().parents[2]
GRAPH = ROOT / "src" / "spray_launch" / "config" / "spray_run.yaml"


def test_scenario_overrides_from_speed_and_items():
    over = spray_run.scenario_overrides(
        0.12, ["row.first_leaf_x=0.6", "row.spacing=[0.4, 0.4]", "platform.jolts.enabled=false"]
    )
    assert over == {
        "platform": {"speed_profile": {"type": "constant", "speed": 0.12}, "jolts": {"enabled": False}},
        "row": {"first_leaf_x": 0.6, "spacing": [0.4, 0.4]},
    }
    assert spray_run.scenario_overrides(None, []) == {}
    with pytest.raises(LaunchError):
        spray_run.scenario_overrides(0.0, [])
    with pytest.raises(LaunchError):
        spray_run.scenario_overrides(None, ["row.first_leaf_x=1", "row.first_leaf_x.y=2"])


def test_launch_overrides_make_a_valid_graph_with_the_evaluator(tmp_path):
    ns = type(
        "A",
        (),
        dict(
            mode="realtime",
            method="baseline",
            no_record=True,
            out=str(tmp_path),
            verbose=False,
            seed=4,
            leaves=3,
            domain=77,
            set=["planner.parameters.servo_gain=6.0"],
        ),
    )()
    g = build_graph(
        load_graph_file(GRAPH),
        source=GRAPH,
        run_dir=tmp_path,
        overrides=spray_run.launch_overrides(ns, tmp_path / "scenario.yaml"),
    )
    assert g.settings["mode"] == "realtime" and g.settings["method"] == "baseline"
    assert g.settings["domain_id"] == 77 and not g.settings["record"] and "recorder" in g.disabled
    sim = g.node("simulator").parameters
    assert sim["seed"] == 4 and sim["num_leaves"] == 3 and sim["scenario_file"] == str(tmp_path / "scenario.yaml")
    ev = g.node("evaluator")
    assert ev.parameters["output_dir"] == str(tmp_path) and not ev.required
    assert g.node("planner").parameters["servo_gain"] == 6.0
    names = [n.name for n in g.nodes]
    assert names.index("evaluator") < names.index("simulator")  # up before the simulator publishes


def _results():
    return {
        "complete": True,
        "finished": "finished: platform passed the last leaf",
        "leaves": [
            {
                "id": 0,
                "d": 0.04,
                "h": 0.21,
                "position": [1.2, -0.3, 0.1],
                "sprayed": True,
                "effective": True,
                "max_horizontal": 0.051,
                "max_height": 0.004,
                "spray_time": 0.5,
                "reason": "",
            },
            {
                "id": 1,
                "d": 0.05,
                "h": 0.29,
                "position": [1.7, -0.35, 0.15],
                "sprayed": True,
                "effective": False,
                "max_horizontal": 0.31,
                "max_height": 0.02,
                "spray_time": 0.5,
                "reason": "spot off the centroid",
            },
            {
                "id": 2,
                "d": 0.05,
                "h": 0.29,
                "position": [2.2, -0.3, 0.15],
                "sprayed": False,
                "effective": False,
                "max_horizontal": 0.0,
                "max_height": 0.0,
                "spray_time": 0.0,
                "reason": "ABORT: no convergence",
            },
        ],
        "summary": {
            "leaves": 3,
            "effective": 1,
            "effective_rate": 1 / 3,
            "sprayed": 2,
            "worst_horizontal": 0.31,
            "worst_height": 0.02,
        },
        "joint_margins": {"waist": {"min_margin": 0.2}, "elbow": {"min_margin": 0.06}},
        "joint_samples_out_of_range": 0,
        "nozzle_open_without_target": 0,
        "nozzle_open_without_target_samples": 0,
        "nozzle_open_checks": 31,
        "counts": {"nozzle_openings": 2},
        "simulator_status": {
            "sim_time": 20.5,
            "hand_frames": 615.0,
            "commands": 615.0,
            "lockstep_timeouts": 0.0,
            "joint_limit_hits": 0.0,
        },
    }


def test_report_lines_one_per_leaf_and_a_summary():
    lines = spray_run.report_lines(_results(), 42.0)
    assert lines[0].startswith("leaf  0: sprayed") and "0.051 d" in lines[0] and "effective" in lines[0]
    assert "INEFFECTIVE" in lines[1] and "spot off the centroid" in lines[1]
    assert lines[2].startswith("leaf  2: not sprayed") and "ABORT: no convergence" in lines[2]
    assert lines[3].startswith("summary: 1/3 effective (33%), 2 sprayed")
    assert "elbow 0.060" in lines[4] and "open without a tracked target 0 times" in lines[5]
    assert "sim 20.5 s in 42.0 s wall, 615 hand frames" in lines[6]


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_progress_printer_prints_each_settled_leaf_as_the_final_table_and_a_progress_line(tmp_path):
    import io
    import json

    rows = _results()["leaves"]
    path, out, clock = tmp_path / "progress.jsonl", io.StringIO(), FakeClock()
    live = spray_run.ProgressPrinter(path, 3, out=out, period=5.0, clock=clock)
    live.poll()  # no file yet: nothing, no error
    assert out.getvalue() == ""
    clock.t += 5.0
    live.poll()
    assert out.getvalue() == "[   5.0 s] 0/3 leaves judged; no progress from the evaluator yet\n"
    with open(path, "w") as f:  # a record, another one still being written (half a line)
        f.write(json.dumps({"progress": {"sim_time": 4.0, "judged": 0, "leaves": 3}}) + "\n")
        f.write(json.dumps({"leaf": rows[0], "sim_time": 4.5}) + "\n" + json.dumps({"leaf": rows[1]})[:20])
    clock.t += 1.0
    live.poll()
    assert out.getvalue().splitlines()[-1] == "[   6.0 s] " + spray_run.leaf_line(rows[0])
    with open(path, "a") as f:
        f.write(json.dumps({"leaf": rows[1]})[20:] + "\n" + json.dumps({"leaf": rows[0]}) + "\n")
    clock.t += 4.0
    live.poll()
    lines = out.getvalue().splitlines()
    assert lines[-2] == "[  10.0 s] " + spray_run.leaf_line(rows[1])  # leaf 0 again: printed once only
    assert lines[-1] == "[  10.0 s] 2/3 leaves judged; sim 4.0 s in 10.0 s wall (0.40x)"
    assert live.revised(_results()) == []
    changed = _results()
    changed["leaves"][1]["effective"] = True
    assert len(live.revised(changed)) == 1 and "printed live as" in live.revised(changed)[0]


def test_error_plot_is_written(tmp_path):
    from spray_eval import run_plots

    p = run_plots.plot_errors(_results(), tmp_path / "errors.png")
    assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    track = {
        "xyz": np.array([[1.0, -0.3, 0.2], [1.2, -0.3, 0.21], [1.3, -0.3, 0.2]]),
        "open": np.array([False, True, False]),
    }
    p = run_plots.plot_nozzle_path(_results(), track, tmp_path / "path.png")
    assert p.is_file() and p.stat().st_size > 1000
