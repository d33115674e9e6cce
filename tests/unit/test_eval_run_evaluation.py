"""The evaluator's logic without ROS (spray_eval.run_evaluation): leaf markers, attribution of sprays to leaves,
the nozzle-without-target rule, joint margins, crop -> leaf mapping and the results document, on synthetic
message sequences.

Run: scripts/run.sh python -m pytest tests/unit/test_eval_run_evaluation.py -q
"""

import json
import math

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS, Q_MAX, Q_MIN
from spray_eval.metrics import SprayEvaluator
from spray_eval.run_evaluation import (
    CropLeafMap,
    JointRangeMonitor,
    LeafInfo,
    NozzleTargetMonitor,
    RunEvaluation,
    nearest_leaf,
    parse_leaf_text,
    quaternion_matrix,
)

DT = 1.0 / 30.0
LEAVES = [
    LeafInfo(0, 0.04, 0.10, 0.10 + 2.8 * 0.04, (1.20, -0.32, 0.10)),
    LeafInfo(1, 0.05, 0.15, 0.15 + 2.8 * 0.05, (1.70, -0.36, 0.15)),
]


# ---------------------------------------------------------------------------------------------- small parts
def test_parse_leaf_text_reads_the_simulator_marker_text():
    v = parse_leaf_text("id=3 d=0.04200 h1=0.10000 h=0.21760")
    assert v == {"id": 3, "d": 0.042, "h1": 0.1, "h": 0.2176}


@pytest.mark.parametrize("text", ["", "id=1 d=0.04 h1=0.1", "id=1 d=0 h1=0.1 h=0.2", "leaf 1"])
def test_parse_leaf_text_rejects_incomplete_or_bad_text(text):
    with pytest.raises(ValueError):
        parse_leaf_text(text)


def test_nearest_leaf_by_centroid_and_horizontally():
    leaves = {lf.leaf_id: lf for lf in LEAVES}
    assert nearest_leaf(leaves, (1.21, -0.31, 0.10)) == 0
    assert nearest_leaf(leaves, (1.69, -0.36, 0.15)) == 1
    # horizontally the point is above leaf 0, in 3-D it is nearer to leaf 1's height... still leaf 0 by x, y
    assert nearest_leaf(leaves, (1.30, -0.32, 5.0), horizontal=True) == 0
    assert nearest_leaf({}, (0, 0, 0)) is None


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.0, 0.0, 1.2), (0.03, -0.02, -0.97), (0.5, 0.4, 2.5)])
def test_quaternion_matrix_matches_rpy(rpy):
    r, p, y = rpy
    # quaternion of Rz(y) Ry(p) Rx(r) (the standard formula), checked against spray_core's rotation matrices
    cr, sr, cp, sp, cy, sy = (
        math.cos(r / 2),
        math.sin(r / 2),
        math.cos(p / 2),
        math.sin(p / 2),
        math.cos(y / 2),
        math.sin(y / 2),
    )
    q = (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )
    np.testing.assert_allclose(quaternion_matrix(*q), tf.rpy_matrix(r, p, y), atol=1e-12)
    np.testing.assert_allclose(quaternion_matrix(*(2 * v for v in q)), tf.rpy_matrix(r, p, y), atol=1e-12)
    with pytest.raises(ValueError):
        quaternion_matrix(0, 0, 0, 0)


# --------------------------------------------------------------------------------- nozzle without a target
def _frames(mon, t0, t1, ok=True):
    t = t0
    while t < t1 - 1e-9:
        mon.features(t, ok)
        mon.check(t)
        t += DT
    return t


def test_nozzle_open_with_fresh_ok_features_is_fine():
    mon = NozzleTargetMonitor()
    _frames(mon, 0.0, 1.0)
    mon.nozzle(True, now=1.0)
    _frames(mon, 1.0, 1.5)
    mon.nozzle(False)
    _frames(mon, 1.5, 2.0, ok=False)  # no target, but the nozzle is closed
    assert mon.episodes == 0 and mon.samples == 0 and mon.open_checks > 10


def test_nozzle_opened_before_any_features_counts():
    mon = NozzleTargetMonitor()
    mon.nozzle(True, now=0.5)
    assert mon.episodes == 1 and "no features" in mon.events[0][1]


def test_features_that_stop_coming_while_open_count_once_after_max_age():
    mon = NozzleTargetMonitor(max_age=0.1)
    t = _frames(mon, 0.0, 0.5)
    mon.nozzle(True, now=t)
    last = t - DT
    for k in range(10):  # truth samples go on, features do not
        mon.check(t + k * DT)
    late = [k for k in range(10) if t + k * DT - last > 0.1]
    assert mon.samples == len(late) > 0
    assert mon.episodes == 1 and "old" in mon.events[0][1]


def test_lost_target_closed_within_the_reaction_time_is_fine_but_left_open_counts():
    mon = NozzleTargetMonitor(max_age=0.1, reaction=0.1)
    t = _frames(mon, 0.0, 0.5)
    mon.nozzle(True, now=t)
    t = _frames(mon, t, 0.8)
    t = _frames(mon, t, t + 2.5 * DT, ok=False)  # 3 bad frames (0.067 s of bad stamps): within the reaction
    mon.nozzle(False)
    assert mon.episodes == 0
    t = _frames(mon, t, t + 0.3)
    mon.nozzle(True, now=t)
    _frames(mon, t, t + 0.3, ok=False)  # bad for 0.3 s with the nozzle open
    assert mon.episodes == 1 and "no tracked target" in mon.events[0][1]
    # a second episode after the target came back and was lost again
    t = _frames(mon, t + 0.3, t + 0.6)
    _frames(mon, t, t + 0.3, ok=False)
    assert mon.episodes == 2


# ------------------------------------------------------------------------------------------ joints, crops
def test_joint_margins_by_name_and_out_of_range_samples():
    mon = JointRangeMonitor()
    mid = (Q_MIN + Q_MAX) / 2
    names = list(reversed(ACTIVE_JOINTS))
    mon.sample(0.0, names, list(reversed(mid)))
    q = mid.copy()
    q[2] = Q_MAX[2] - 0.05
    mon.sample(0.1, names, list(reversed(q)))
    rep = mon.report()
    assert rep["elbow"]["min_margin"] == pytest.approx(0.05) and rep["elbow"]["at"] == 0.1
    assert rep["waist"]["min_margin"] == pytest.approx((Q_MAX[0] - Q_MIN[0]) / 2)
    assert mon.out_of_range == 0
    q[1] = Q_MIN[1] - 0.01
    mon.sample(0.2, ACTIVE_JOINTS, q)
    assert mon.out_of_range == 1 and mon.report()["shoulder"]["min_margin"] == pytest.approx(-0.01)
    with pytest.raises(ValueError):
        mon.sample(0.3, ACTIVE_JOINTS[:3], q[:3])
    with pytest.raises(ValueError):
        mon.sample(0.3, ACTIVE_JOINTS, [np.nan, 0, 1, 0])


def test_crop_positions_in_base_link_map_to_leaves_through_the_true_base_pose():
    leaves = {lf.leaf_id: lf for lf in LEAVES}
    m = CropLeafMap()
    assert m.leaf_of(5) is None
    m.crops(0.0, [(5, (1.2, -0.32, 0.1))], leaves)  # no base pose yet: nothing mapped
    assert m.leaf_of(5) is None
    # the platform has driven 0.9 m and is yawed by 0.02 rad: leaf 1 is 0.8 m ahead in base_link
    for t, x in ((0.9, 0.7), (1.0, 0.9), (1.1, 1.1)):
        m.base_pose(t, tf.make_transform(tf.rot_z(0.02), (x, 0.0, 0.0)))
    R = tf.rot_z(0.02)
    in_base = R.T @ (np.array(LEAVES[1].position) - np.array([0.9, 0.0, 0.0]))
    m.crops(1.01, [(7, in_base), (8, R.T @ (np.array(LEAVES[0].position) - [0.9, 0, 0]))], leaves)
    assert m.leaf_of(7) == 1 and m.leaf_of(8) == 0


# --------------------------------------------------------------------------------------------- whole run
def _frames_run(ev, t0, t1, target, horizontal, height, nozzle, features_ok=True):
    """Frames of the lockstep order: the truth sample of t, then the features of the frame t, then the planner's
    nozzle command and task state answering it (the state of the last logged one; nozzle None: no answer, as
    when the features stopped)."""
    t = t0
    while t < t1 - 1e-9:
        ev.spray_target(t, target)
        ev.spray_error(t, horizontal, height)
        ev.features(t, features_ok)
        if nozzle is not None:  # the planner: nozzle command, then the task state of the same frame
            ev.nozzle(nozzle)
            last = ev.task_log[-1] if ev.task_log else None
            ev.task_state(
                t,
                last.state if last else "IDLE",
                last.reason if last else "start",
                last.crop_id if last else -1,
                nozzle,
            )
        t += DT
    return t


def test_nozzle_commands_act_one_frame_and_10_ms_after_the_frame_they_answer_whatever_the_arrival_order():
    spans = []
    for truth_first in (True, False):
        ev = RunEvaluation(spray_duration=0.5)
        ev.set_leaves(LEAVES)
        opened = []
        for k in range(60):
            t = k * DT
            cmd = 10 <= k < 25  # the planner sprays on 15 frames (0.5 s)
            if truth_first:
                ev.spray_target(t, LEAVES[0].position)
                ev.spray_error(t, 0.02, 0.0)
            ev.features(t, True)
            ev.nozzle(cmd)
            ev.task_state(t, "SPRAY" if cmd else "IDLE", "", -1, cmd)
            if not truth_first:  # the truth of t arrives after the answer to t: same result
                ev.spray_target(t, LEAVES[0].position)
                ev.spray_error(t, 0.02, 0.0)
            opened.append(cmd)
        res = ev.results()
        lf = res["leaves"][0]
        spans.append((lf["samples"], lf["spray_time"]))
        assert lf["effective"] and lf["sprays"] == 1
        assert res["nozzle_latency"] == pytest.approx(DT + 0.010)
    # open from 10 DT + latency to 25 DT + latency: the samples of frames 12..26 (15), each held one period
    assert spans[0] == spans[1] == (15, pytest.approx(15 * DT))


def test_run_attributes_each_spray_to_the_leaf_the_spray_line_meets():
    ev = RunEvaluation(spray_duration=0.5)
    # samples before the (latched) leaves arrive are kept and judged later
    t = _frames_run(ev, 0.0, 0.3, LEAVES[0].position, 3.0, 0.5, False)
    assert ev.sprays is None
    assert ev.set_leaves(LEAVES) and not ev.set_leaves(LEAVES[:1])  # the first row stays
    ev.base_pose(0.0, np.eye(4))
    ev.crops(0.0, [(11, LEAVES[0].position), (12, LEAVES[1].position)])
    ev.task_state(t, "PREPOSITION", "next crop 11", 11, False)
    ev.task_state(t + DT, "PREPOSITION", "next crop 11", 11, False)  # repeated: not logged again
    t = _frames_run(ev, t, t + 0.2, LEAVES[0].position, 0.5, 0.1, False)
    # leaf 0: open for 15 frames, spot 0.05 d off, height 1 % off -> effective
    ev.task_state(t, "SPRAY", "converged", 11, True)
    t = _frames_run(ev, t, t + 0.5 - DT / 2, LEAVES[0].position, 0.05, 0.01, True)
    ev.task_state(t, "RELEASE", "sprayed 0.50 s", 11, False)
    # the nozzle closes; samples just after the close (latency) still count, with the same small errors
    t = _frames_run(ev, t, t + 2 * DT - 1e-6, LEAVES[0].position, 0.05, 0.01, False)
    t = _frames_run(ev, t, t + 0.5, LEAVES[1].position, 2.0, 0.3, False)
    # leaf 1: the spot drifts to 0.3 d during the spray -> ineffective, and its reason says why
    ev.task_state(t, "SPRAY", "converged", 12, True)
    t = _frames_run(ev, t, t + 0.25, LEAVES[1].position, 0.05, -0.02, True)
    t = _frames_run(ev, t, t + 0.3, LEAVES[1].position, 0.3, -0.02, True)
    ev.task_state(t, "RELEASE", "sprayed 0.50 s", 12, False)
    t = _frames_run(ev, t, t + 0.3, LEAVES[1].position, 0.3, -0.02, False)
    res = ev.results()
    json.dumps(res, allow_nan=False)  # the document is strict JSON
    by_id = {lf["id"]: lf for lf in res["leaves"]}
    assert by_id[0]["effective"] and by_id[0]["sprays"] == 1
    assert by_id[0]["spray_time"] == pytest.approx(15 * DT) == by_id[0]["longest_spray"]
    assert by_id[0]["max_horizontal"] == pytest.approx(0.05) and by_id[0]["max_height"] == pytest.approx(0.01)
    assert not by_id[1]["effective"] and by_id[1]["sprayed"]
    assert by_id[1]["max_horizontal"] == pytest.approx(0.3) and "spot off the centroid" in by_id[1]["reason"]
    assert res["summary"]["effective"] == 1 and res["summary"]["sprayed"] == 2
    assert [e["state"] for e in res["task_log"]] == ["IDLE", "PREPOSITION", "SPRAY", "RELEASE", "SPRAY", "RELEASE"]
    assert res["task_log"][-1]["leaf_id"] == 1
    assert res["nozzle_open_without_target"] == 0 and res["counts"]["nozzle_openings"] == 2
    assert res["crop_to_leaf"] == {"11": 0, "12": 1}


def test_a_spray_that_moves_to_another_leaf_counts_for_each_leaf_separately():
    ev = RunEvaluation(spray_duration=0.5)
    ev.set_leaves(LEAVES)
    t = _frames_run(ev, 0.0, 0.2, LEAVES[0].position, 1.0, 0.0, False)
    t = _frames_run(ev, t, t + 0.3, LEAVES[0].position, 0.02, 0.0, True)
    t = _frames_run(ev, t, t + 0.3, LEAVES[1].position, 0.02, 0.0, True)
    _frames_run(ev, t, t + 0.2, LEAVES[1].position, 0.02, 0.0, False)
    by_id = {lf["id"]: lf for lf in ev.results()["leaves"]}
    assert by_id[0]["sprays"] == by_id[1]["sprays"] == 1
    assert not by_id[0]["effective"] and not by_id[1]["effective"]  # each 0.3 s: cut short
    assert "cut short" in by_id[0]["reason"]
    # 0.6 s open in all (to a sample period), split at the switch of leaves, each spray short of 0.5 s
    assert by_id[0]["spray_time"] + by_id[1]["spray_time"] == pytest.approx(0.6, abs=1.5 * DT)
    assert max(by_id[0]["longest_spray"], by_id[1]["longest_spray"]) < 0.5


def test_run_reasons_for_leaves_not_sprayed_come_from_the_task_log():
    ev = RunEvaluation()
    leaves = [
        *LEAVES,
        LeafInfo(2, 0.04, 0.1, 0.212, (2.2, -0.32, 0.1)),
        LeafInfo(3, 0.04, 0.1, 0.212, (2.7, -0.32, 0.1)),
    ]
    ev.set_leaves(leaves)
    ev.base_pose(0.0, np.eye(4))
    ev.crops(0.0, [(1, leaves[0].position), (2, leaves[1].position), (3, leaves[2].position)])
    ev.task_state(1.0, "TARGET", "crop 1 in view", 1, False)
    ev.task_state(2.0, "ABORT", "no convergence within 3.0 s", 1, False)
    ev.task_state(3.0, "TARGET", "crop 2 in view", 2, False)
    _frames_run(ev, 0.0, 4.0, leaves[0].position, 1.0, 0.2, False)
    res = {lf["id"]: lf for lf in ev.results()["leaves"]}
    assert res[0]["reason"] == "ABORT: no convergence within 3.0 s"
    assert res[1]["reason"] == "run ended in TARGET: crop 2 in view"
    assert res[2]["reason"] == "localized but never selected by the spray task"
    ev.task_state(4.0, "PREPOSITION", "next crop 3", 3, False)  # crop 2 left without an ABORT
    res = {lf["id"]: lf for lf in ev.results()["leaves"]}
    assert res[1]["reason"] == "dropped in TARGET (crop 2 in view): the task went on to crop 3 (next crop 3)"
    assert res[2]["reason"].startswith("run ended in PREPOSITION")
    assert res[3]["reason"] == "never localized by the scene camera"
    assert not any(lf["sprayed"] for lf in res.values())


def test_run_counts_a_nozzle_left_open_after_the_features_stopped():
    ev = RunEvaluation()
    ev.set_leaves(LEAVES)
    t = _frames_run(ev, 0.0, 0.5, LEAVES[0].position, 0.02, 0.0, False)
    t = _frames_run(ev, t, t + 0.2, LEAVES[0].position, 0.02, 0.0, True)
    for k in range(10):  # truth goes on, no features any more, nozzle still open
        ev.spray_target(t + k * DT, LEAVES[0].position)
        ev.spray_error(t + k * DT, 0.02, 0.0)
    res = ev.results()
    assert res["nozzle_open_without_target"] == 1 and res["nozzle_open_without_target_samples"] >= 6


def test_target_and_error_of_a_stamp_pair_in_either_order_and_a_lost_part_is_counted():
    ev = RunEvaluation()
    ev.set_leaves(LEAVES)
    # each topic in order, the errors running ahead of the targets; stamp 0 lost its target, stamp 5 its error
    for kind, k in (("e", 0), ("e", 1), ("e", 2), ("t", 1), ("e", 3), ("t", 2), ("e", 4), ("t", 3), ("t", 4), ("t", 5)):
        if kind == "e":
            ev.spray_error(k * DT, math.nan if k == 4 else 0.02, 0.0)  # NaN: spot undefined, an infinite error
        else:
            ev.spray_target(k * DT, LEAVES[1].position if k == 2 else LEAVES[0].position)
    assert ev.errors == {"spray target missing for a truth stamp": 1}  # stamp 5 may still get its error
    ev.nozzle(True)
    ev.task_state(0.0, "SPRAY", "", -1, True)  # open from 0 + latency: samples 2, 3, 4 are open
    res = ev.results()
    assert res["input_errors"] == {
        "spray target missing for a truth stamp": 1,
        "spray error missing for a truth stamp": 1,
    }
    assert res["counts"]["truth_samples"] == 5
    s0, s1 = ev.sprays.leaves[0], ev.sprays.leaves[1]
    assert (s0.samples, s1.samples) == (2, 1) and s0.max_horizontal == math.inf and s1.max_horizontal == 0.02


def test_a_watchdog_close_without_a_decision_ends_the_spray_at_the_latest_truth():
    ev = RunEvaluation(spray_duration=0.5)
    ev.set_leaves(LEAVES)
    t = _frames_run(ev, 0.0, 0.2, LEAVES[0].position, 1.0, 0.0, False)
    ev.task_state(t, "SPRAY", "converged", -1, True)
    t = _frames_run(ev, t, t + 0.2, LEAVES[0].position, 0.02, 0.0, True)
    for k in range(6):  # the features stop: truth goes on for 0.2 s, the planner decides nothing
        ev.spray_target(t + k * DT, LEAVES[0].position)
        ev.spray_error(t + k * DT, 0.02, 0.0)
    ev.nozzle(False)  # the planner's watchdog
    _frames_run(ev, t + 6 * DT, t + 0.5, LEAVES[0].position, 0.5, 0.0, None)
    lf = ev.results()["leaves"][0]
    # decided open at frame 6: open from the sample of frame 8 (6 DT + latency) up to the truth of the close
    # (frame 17, closed): samples 8..16, each held one period, although the task decided only until frame 11
    assert lf["max_horizontal"] == pytest.approx(0.02) and lf["samples"] == 9
    assert lf["spray_time"] == pytest.approx(9 * DT, abs=1e-6)


def test_a_close_received_before_its_decision_acts_at_the_decision_even_with_the_truth_far_ahead():
    ev = RunEvaluation(spray_duration=0.5)
    ev.set_leaves(LEAVES)
    for k in range(60):  # the truth is processed first, all of it
        ev.spray_target(k * DT, LEAVES[0].position)
        ev.spray_error(k * DT, 0.02 if k < 30 else 0.5, 0.0)  # the spot leaves the centroid after frame 29
    for k in range(40):  # then the planner's answers: command first, state second; open on frames 10..24
        ev.features(k * DT, True)
        ev.nozzle(10 <= k < 25)
        ev.task_state(k * DT, "SPRAY" if 10 <= k < 25 else "TARGET", "", -1, 10 <= k < 25)
    lf = ev.results()["leaves"][0]
    assert lf["effective"] and lf["samples"] == 15 and lf["max_horizontal"] == pytest.approx(0.02)


# Effectiveness exactly as defined (spray_eval.metrics), on constructed truth traces at the simulator's 30 Hz ----


def _trace(spans, spray_duration=0.5, rate=30.0, t_end=3.0):
    """Judge a trace: spans = [(t_open, t_close, horizontal, height)] of leaf 0 (closed elsewhere)."""
    ev = SprayEvaluator([(0, 0.04, 0.212)], spray_duration)
    for k in range(int(t_end * rate)):
        t = k / rate
        span = next((sp for sp in spans if sp[0] <= t < sp[1]), None)
        ev.sample(t, span is not None, 0, *(span[2:] if span else (0.0, 0.0)))
    return ev.results()[0]


@pytest.mark.parametrize(
    "spans, effective, why",
    [
        ([(1.0, 1.5, 0.05, 0.01)], True, ""),  # one continuous 0.5 s spray on target
        ([(1.0, 1.55, 0.05, 0.01)], True, ""),
        ([(1.0, 1.3, 0.05, 0.01), (1.6, 1.9, 0.05, 0.01)], False, "cut short"),  # 0.3 + 0.3 s: never added up
        ([(1.0, 1.45, 0.05, 0.01)], False, "cut short"),  # 0.45 s (0.9 x 0.5 s passed before)
        ([(1.0, 1.5, 0.12, 0.01)], False, "spot off the centroid (0.12 d)"),
        ([(1.0, 1.5, 0.05, 0.06)], False, "nozzle height off"),
        # a short spray off target, then a complete one on target: the leaf got its spray
        ([(0.5, 0.7, 0.3, 0.01), (1.0, 1.5, 0.05, 0.01)], True, ""),
    ],
)
def test_an_effective_spray_is_one_continuous_spray_of_the_whole_duration_on_target(spans, effective, why):
    leaf = _trace(spans)
    assert leaf.effective(0.5) is effective
    assert why in leaf.reason and (effective or leaf.reason)
    assert leaf.sprays == len(spans)


def test_the_spray_time_is_the_open_time_to_one_sample_period():
    leaf = _trace([(1.0, 1.5, 0.05, 0.01), (2.0, 2.2, 0.05, 0.01)])
    assert [round(sp.duration, 6) for sp in leaf.spray_log] == [0.5, 0.2]
    assert leaf.longest_spray == pytest.approx(0.5) and leaf.spray_time == pytest.approx(0.7)


def test_constraint_watch_counts_entries_into_each_condition():
    from spray_eval.metrics import ConstraintWatch

    w = ConstraintWatch(joint_band=0.1)
    frames = [  # (engaged, in view, margins)
        (False, False, [0.5, 0.5, 0.5]),  # not targeting: a leaf out of view is no loss
        (True, False, [0.5, 0.5, 0.5]),  # targeted, entering at the border: not yet in view, no loss
        (True, True, [0.5, 0.3, 0.5]),
        (True, False, [0.5, 0.08, 0.5]),  # lost while targeted; the shoulder enters its band
        (True, False, [0.5, 0.05, 0.5]),  # the same stretch: counted once
        (True, True, [0.5, 0.2, 0.5]),
        (True, False, [0.09, 0.2, 0.5]),  # a second loss, a second approach (another joint)
    ]
    for f in frames:
        w.frame(*f)
    assert (w.fov_losses, w.joint_approaches) == (2, 2) and w.min_joint_margin == pytest.approx(0.05)


def test_a_leaf_is_settled_once_the_task_went_on_and_its_row_then_is_the_final_one():
    leaves = [
        LeafInfo(0, 0.04, 0.10, 0.212, (1.20, -0.32, 0.10)),  # sprayed
        LeafInfo(1, 0.04, 0.10, 0.212, (1.45, -0.32, 0.10)),  # never worked on
        LeafInfo(2, 0.05, 0.15, 0.29, (1.70, -0.36, 0.15)),  # worked on, aborted
        LeafInfo(3, 0.04, 0.10, 0.212, (2.20, -0.32, 0.10)),  # the last one
    ]
    ev = RunEvaluation(spray_duration=0.5)
    ev.set_leaves(leaves)
    ev.base_pose(0.0, np.eye(4))
    ev.crops(0.0, [(10 + lf.leaf_id, lf.position) for lf in leaves])
    ev.task_state(0.0, "PREPOSITION", "next crop 10", 10, False)
    t = _frames_run(ev, 0.0, 0.3, leaves[0].position, 0.5, 0.1, False)
    ev.task_state(t, "SPRAY", "converged", 10, True)
    t = _frames_run(ev, t, t + 0.5 - DT / 2, leaves[0].position, 0.05, 0.01, True)
    ev.task_state(t, "RELEASE", "sprayed 0.50 s", 10, False)
    t = _frames_run(ev, t, t + 0.2, leaves[0].position, 0.05, 0.01, False)
    assert ev.settled_leaves() == []  # the task has not gone on yet
    ev.task_state(t, "PREPOSITION", "next crop 12", 12, False)
    assert ev.settled_leaves() == []  # the truth is not judged up to that moment yet
    t = _frames_run(ev, t, t + 0.2, leaves[2].position, 2.0, 0.3, False)
    assert ev.settled_leaves() == [0]
    live = {r["id"]: r for r in ev.leaf_rows()}
    ev.task_state(t, "ABORT", "no convergence within 3.0 s", 12, False)
    t = _frames_run(ev, t, t + 0.2, leaves[2].position, 2.0, 0.3, False)
    ev.task_state(t, "PREPOSITION", "next crop 13", 13, False)
    t = _frames_run(ev, t, t + 0.3, leaves[3].position, 2.0, 0.3, False)
    assert ev.settled_leaves() == [0, 1, 2]  # leaf 1 too: the task went on from leaf 2, further along the row
    live.update({r["id"]: r for r in ev.leaf_rows() if r["id"] in (1, 2)})
    ev.task_state(t, "TARGET", "crop 13 in view", 13, False)
    _frames_run(ev, t, t + 0.5, leaves[3].position, 0.5, 0.1, False)
    assert 3 not in ev.settled_leaves()  # the last leaf: final at the end only
    final = {r["id"]: r for r in ev.results()["leaves"]}
    for i in (0, 1, 2):
        assert live[i] == final[i]
    assert final[0]["effective"] and final[1]["reason"] == "localized but never selected by the spray task"
    assert final[2]["reason"] == "ABORT: no convergence within 3.0 s"


def test_a_leaf_the_task_comes_back_to_is_not_settled():
    ev = RunEvaluation()
    ev.set_leaves(LEAVES)
    ev.base_pose(0.0, np.eye(4))
    ev.crops(0.0, [(1, LEAVES[0].position), (2, LEAVES[1].position)])
    ev.task_state(0.0, "PREPOSITION", "next crop 1", 1, False)
    ev.task_state(0.1, "PREPOSITION", "next crop 2", 2, False)
    ev.task_state(0.2, "PREPOSITION", "next crop 1", 1, False)
    _frames_run(ev, 0.0, 1.0, LEAVES[0].position, 2.0, 0.3, False)
    assert ev.settled_leaves() == [1]  # leaf 0 is worked on again: open; the task went on from leaf 1
