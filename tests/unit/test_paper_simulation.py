"""The offline reproduction of the paper's simulation: the behaviour the paper reports, on rendered images."""

from dataclasses import replace

import numpy as np
import pytest

from spray_eval import paper_simulation as ps


@pytest.fixture(scope="module")
def fig10():
    return ps.run_scenario(ps.SCENARIOS["fig10"])


def test_fig10_potential_field_converges_tracks_and_respects_every_constraint(fig10):
    logs, summary = fig10
    pf = summary["potential_field"]
    assert pf["lost_target_at_cycle"] is None
    assert pf["cycles_to_converge"] is not None and pf["cycles_to_converge"] <= 25  # paper: about 13
    assert np.all(np.abs(pf["steady_error_px"]) < 3.0)  # paper: about −3, −4, 1 px
    # The camera ends up moving with the crop: velocity → −(robot velocity), the paper's Fig 10B.
    np.testing.assert_allclose(pf["steady_camera_velocity"], -ps.ROBOT_VELOCITY, atol=0.01)
    assert pf["min_distance_to_fov_border_px"] > 0.0
    assert min(pf["min_joint_margin_rad"]) > 0.0
    # The features were measured on rendered masks, not copied from the exact projection: they differ a little.
    s, s_true = np.array(logs["potential_field"].s), np.array(logs["potential_field"].s_true)
    assert 0.0 < np.max(np.abs(s - s_true)) < 2.0


def test_fig10_baseline_lags_the_moving_crop(fig10):
    _, summary = fig10
    bl, pf = summary["baseline"], summary["potential_field"]
    assert np.linalg.norm(bl["steady_error_px"][:2]) > 10 * np.linalg.norm(pf["steady_error_px"][:2])


def test_fig9_baseline_leaves_the_joint_range_and_the_potential_field_does_not():
    _, summary = ps.run_scenario(ps.SCENARIOS["fig9"])
    assert min(summary["baseline"]["min_joint_margin_rad"]) < 0.0
    assert min(summary["potential_field"]["min_joint_margin_rad"]) > 0.0
    assert summary["potential_field"]["cycles_to_converge"] is not None


def test_fig9_at_the_reachs_end_the_baseline_passes_the_waist_and_the_lower_arm():
    # The paper's Fig 9 pair, where the search finds it; the improved method holds the waist there but not the
    # lower arm (docs/RESULTS.md §1), so only its waist and its distance from the baseline are asserted.
    _, summary = ps.run_scenario(ps.SCENARIOS["fig9_reach_end"])
    bl, pf = summary["baseline"]["min_joint_margin_rad"], summary["potential_field"]["min_joint_margin_rad"]
    assert bl[0] < 0.0 and bl[2] < 0.0
    assert pf[0] > 0.0 and min(pf) > min(bl) + 0.5


@pytest.fixture(scope="module")
def fig8():
    return ps.run_scenario(ps.SCENARIOS["fig8"])


def test_fig8_baseline_loses_the_leaf_and_the_potential_field_keeps_it_in_the_region(fig8):
    _, summary = fig8
    bl, pf = summary["baseline"], summary["potential_field"]
    assert bl["min_distance_to_fov_border_px"] < 0.0 and bl["lost_target_at_cycle"] is not None
    assert pf["lost_target_at_cycle"] is None and pf["min_distance_to_fov_border_px"] > 0.0
    assert pf["cycles_to_converge"] is not None


def test_fig8_the_potential_field_keeps_the_leaf_in_at_the_baselines_gain_too():
    scenario = ps.SCENARIOS["fig8"]
    pf = ps.summarize(ps.PaperSimulation(scenario, gain=scenario.baseline_gain).run("potential_field"))
    assert pf["lost_target_at_cycle"] is None and pf["min_distance_to_fov_border_px"] > 0.0


def test_fig8_the_baseline_keeps_the_leaf_in_at_the_improved_methods_gain():
    # The loss is the lag of a low gain, not the start: at λ = 8 s⁻¹ the same start stays in M.
    bl = ps.summarize(ps.PaperSimulation(replace(ps.SCENARIOS["fig8"], baseline_gain=None)).run("baseline"))
    assert bl["lost_target_at_cycle"] is None and bl["min_distance_to_fov_border_px"] > 0.0


def test_latency_holds_the_joints_until_the_first_twist_arrives():
    scenario = replace(ps.SCENARIOS["fig7"], cycles=5, latency_cycles=2)
    q = np.array(ps.PaperSimulation(scenario).run("baseline").q)
    np.testing.assert_array_equal(q[0], q[2])
    assert np.max(np.abs(q[3] - q[2])) > 1e-3


def test_steady_error_only_after_the_error_settles():
    err = np.zeros((30, 3))
    assert ps.first_settled(err, np.zeros(3)) == 0
    err[:12, 0] = 50.0  # a transient of 12 cycles, then 2 px
    err[12:, 0] = 2.0
    assert ps.first_settled(err, np.zeros(3)) == 12
    err[-1, 0] = 9.0  # leaves the band at the last cycle: never settled
    assert ps.first_settled(err, np.zeros(3)) is None


def test_main_writes_the_table_and_plots(tmp_path, capsys):
    assert ps.main(["--out", str(tmp_path), "--scenarios", "fig7"]) == 0
    printed = capsys.readouterr().out
    assert "| Fig 7 | potential_field |" in printed and "| Fig 7 | baseline |" in printed
    assert (tmp_path / "fig7.png").stat().st_size > 10_000
    assert (tmp_path / "table.md").read_text().startswith("| scenario |")
