"""scripts/bench_planner.py on a small case: the two variants it times (the vectorized window and plans computed
as far as read, against the scalar sweep and complete plans) must make the same sprays; it exits 1 if not."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_planner.py"


@pytest.mark.slow  # a closed-loop run
def test_both_variants_spray_the_same(capsys):
    spec = importlib.util.spec_from_file_location("bench_planner", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--seeds", "1", "--leaves", "2", "--speed", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "same spray results for both variants: True" in out
    assert "== now:" in out and "== before:" in out
    # The variant is undone afterwards: the module's code is what the rest of the suite tests.
    from spray_planner import arm_bridge, servo
    from spray_planner.potential_field import plan_trajectory

    assert servo.plan_trajectory is plan_trajectory
    assert arm_bridge.ArmOnRobot._window_uncached is not bench._scalar_window


@pytest.mark.slow  # a closed-loop run
def test_methods_mode_times_both_methods(capsys):
    spec = importlib.util.spec_from_file_location("bench_planner_methods", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--seeds", "1", "--leaves", "2", "--speed", "0.2", "--compare", "methods"]) == 0
    out = capsys.readouterr().out
    assert "== potential_field:" in out and "== baseline:" in out
    # the two loops really ran different methods: the baseline never sprays here, the potential field does
    assert "effective sprays : 0 of 2" in out.split("== baseline:")[1]
    assert "effective sprays : 0 of 2" not in out.split("== baseline:")[0]
    assert "TARGET: potential_field / baseline median" in out and "% of the 33.3 ms frame period" in out
