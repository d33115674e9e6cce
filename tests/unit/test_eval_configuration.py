"""The closed loop's and the benchmark's values come from the shipped graph (spray_eval.configuration), with the
launcher's --set overrides; a bad override fails with a clear error before anything runs."""

import pickle

import pytest

from spray_core.config import ConfigError, from_values, to_values
from spray_eval import benchmark, closed_loop, configuration
from spray_launch.graph import LaunchError


class Stop(Exception):
    """Raised by a patched core to end a run once its configuration is known."""


@pytest.fixture
def task_config(monkeypatch):
    """The TaskConfig the closed loop builds its spray task with (the run stops right there)."""
    seen = {}

    def capture(cfg, *args, **kwargs):
        seen["task"] = cfg
        raise Stop

    monkeypatch.setattr(closed_loop, "SprayTask", capture)
    return seen


def test_the_shipped_graph_gives_the_closed_loop_the_shipped_values():
    c = configuration.resolve()
    assert c.planner.task.method == "potential_field" and c.planner.task.servo_gain == 8.0
    assert c.planner.potential_field.joint_band == 0.1 and c.planner.potential_field.dof == 3  # planner.yaml
    seg = c.scene_localizer.segmentation  # perception.yaml: the values that had drifted in the closed loop
    assert (seg.scale, seg.min_area, seg.max_area_fraction) == (2, 80.0, 0.5)
    assert c.velocity_driver.driver.command_timeout == 0.05  # driver.yaml (the loop had 2.5 frame periods)
    assert c.moment_extractor.tracking.use_roi is True
    assert c.simulator.mode == "lockstep" and c.simulator.sim.truth_rate == 30.0
    assert c.evaluator.spray_duration == 0.5
    assert pickle.loads(pickle.dumps(c)).values() == c.values()  # handed to the benchmark's workers


@pytest.mark.slow  # a closed-loop run
def test_set_planner_servo_gain_reaches_the_closed_loops_task(task_config):
    with pytest.raises(Stop):
        closed_loop.main(["--set", "planner.servo_gain=12", "--leaves", "1"])
    assert task_config["task"].servo_gain == 12.0
    with pytest.raises(Stop):  # the long form of the launcher works too, and --method is --set method=...
        closed_loop.main(["--set", "planner.parameters.servo_gain=9", "--method", "baseline", "--leaves", "1"])
    assert task_config["task"].servo_gain == 9.0 and task_config["task"].method == "baseline"


def test_set_reaches_the_benchmarks_runs(task_config, tmp_path):
    with pytest.raises(Stop):
        benchmark.main(
            [
                "--methods",
                "potential_field",
                "--bands",
                "0.25-0.30",
                "--runs",
                "1",
                "--leaves",
                "1",
                "--jobs",
                "1",
                "--no-plots",
                "--out",
                str(tmp_path / "b"),
                "--set",
                "planner.servo_gain=12",
            ]
        )
    assert task_config["task"].servo_gain == 12.0 and task_config["task"].method == "potential_field"


@pytest.mark.parametrize(
    "override, words",
    [
        ("planner.servo_gian=12", ["servo_gian", "did you mean 'servo_gain'"]),
        ("planner.servo_gain=fast", ["servo_gain", "expected float"]),
        ("planner.servo_gain=100", ["servo_gain", "outside its range [0.1, 30.0] 1/s"]),
        ("scene_localizer.segmentation.scale=1.5", ["segmentation.scale", "expected int"]),
        ("planer.servo_gain=12", ["'planer' is neither a setting", "nor a node of the graph"]),
        ("mode=realtime", ["lockstep"]),
    ],
)
def test_a_bad_override_fails_clearly_before_anything_runs(override, words, monkeypatch, capsys, tmp_path):
    def never(*args, **kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr(closed_loop, "Simulation", never)
    with pytest.raises((ConfigError, LaunchError)) as exc:
        configuration.resolve([override])
    for w in words:
        assert w in str(exc.value)
    assert closed_loop.main(["--set", override]) == 2
    err = capsys.readouterr().err
    assert "invalid configuration" in err and words[0] in err
    with pytest.raises(SystemExit) as e:
        benchmark.main(["--runs", "1", "--leaves", "1", "--out", str(tmp_path / "b"), "--set", override])
    assert e.value.code == 2 and words[0] in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


@pytest.mark.slow  # a closed-loop run
def test_the_loop_records_the_values_it_ran_with(monkeypatch):
    res = closed_loop.run(
        closed_loop.LoopConfig(seed=4, overrides={"row": {"num_leaves": 1}}),
        configuration.resolve(["planner.servo_gain=12"]),
    )
    assert res.settings["planner"]["servo_gain"] == 12.0 and res.settings["simulator"]["seed"] == 4
    assert res.settings["overrides"] == ["planner.servo_gain=12"]
    # the recorded values are a complete configuration again
    assert (
        to_values(from_values(configuration.NODE_CONFIGS["planner"], res.settings["planner"]))
        == res.settings["planner"]
    )
