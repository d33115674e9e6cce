"""The crop scheduler's rule (spray_planner.crop_scheduler) against independent references: the one-arm greedy
schedule, a greedy schedule with its spray times written out here, hand-computed two-arm cases, re-assignment
after a miss and when an arm falls behind, and, on random runs, never one crop on two arms and an audit trail that
accounts for every assignment. The shipped parameter file against its typed configuration; the arms' stretches of
the two-arm robot file.

Run: scripts/run.sh python -m pytest src/spray_planner/test/test_crop_scheduler.py -q
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spray_planner.crop_scheduler import (
    ArmAlongRow,
    CropScheduler,
    SchedulerArm,
    SchedulerSettings,
    SeenCrop,
    arms_in_a_line,
    greedy_assignment,
    greedy_sprays,
)

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "spray_planner"
ARM = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=2.0, speed=0.6)
ROW_Y, CROP_Z = -0.30, 0.02


def scheduler(arms, **changes) -> CropScheduler:
    """Arms in a line (front first, named a0, a1, ...), the greedy's own terms unless `changes` say otherwise:
    no settling, no minimum window time."""
    cfg = SchedulerSettings(**{"settle": 0.0, "min_window_time": 0.0, **changes})
    return CropScheduler([SchedulerArm.along_row(f"a{k}", a) for k, a in enumerate(arms)], cfg)


def crops_at(xs, t=0.0, v=0.0, ids=None):
    ids = range(len(xs)) if ids is None else ids
    return [SeenCrop(i, float(x) - v * t, ROW_Y, CROP_Z) for i, x in zip(ids, xs, strict=True)]


def reference_greedy(leaf_x, v, arms, spray=0.5, settle=0.0):
    """The greedy schedule written out from its definition (kinematic_ceiling's docstring), with spray times:
    [(leaf index, arm index, spray start)] in the order of the row."""

    def move(d, arm):  # rest to rest over d with |a| <= accel, |speed| <= bound (relative to the leaves)
        bound = arm.speed + v
        return 2 * math.sqrt(d / arm.accel) if math.sqrt(d * arm.accel) <= bound else d / bound + bound / arm.accel

    out, last = [], {}
    for i in sorted(range(len(leaf_x)), key=lambda i: leaf_x[i]):
        x, best = leaf_x[i], None
        for a, arm in enumerate(arms):
            start = max((x - arm.x_max) / v, 0.0)
            if a in last:
                start = max(start, last[a][1] + spray + move(x - last[a][0], arm))
            start += settle
            spare = (x - arm.x_min) / v - start - spray
            if spare >= 0 and (best is None or spare > best[0] + 1e-9):  # a tie to the front
                best = (spare, a, start)
        if best is not None:
            out.append((i, best[1], best[2]))
            last[best[1]] = (x, best[2])
    return out


# --------------------------------------------------------------------------------------- batch: the greedy rule
rows = st.lists(st.floats(0.3, 6.0, allow_nan=False), min_size=1, max_size=14, unique=True)


@settings(max_examples=60, deadline=None)
@given(row=rows, v=st.floats(0.1, 0.9), settle=st.sampled_from([0.0, 0.2, 0.4]))
def test_with_one_arm_and_every_crop_known_it_sprays_what_greedy_sprays(row, v, settle):
    s = scheduler([ARM], settle=settle)
    s.update(0.0, crops_at(row), v)
    greedy = greedy_sprays(row, v, ARM, settle=settle)
    assert sorted(s.assigned("a0")) == sorted(greedy)
    assert [i for i, _, _ in reference_greedy(row, v, [ARM], settle=settle)] == greedy


@settings(max_examples=60, deadline=None)
@given(row=rows, v=st.floats(0.1, 0.9), n=st.sampled_from([2, 3]), gap=st.sampled_from([0.0, 0.1]))
def test_with_several_arms_every_crop_goes_where_greedy_assignment_puts_it(row, v, n, gap):
    layout = arms_in_a_line(ARM, n, gap)
    s = scheduler(layout)
    s.update(0.0, crops_at(row), v)
    expected = {i: f"a{a}" for i, a in greedy_assignment(row, v, layout)}
    assert s.assignment == expected
    assert {i: f"a{a}" for i, a, _ in reference_greedy(row, v, layout)} == expected


def test_hand_computed_two_arm_cases():
    """Front stretch [-0.25, 0.25], rear [-0.85, -0.35], 0.5 m/s, 0.5 s sprays. A leaf at 0.5 m: 0.5 s to spare on
    either arm (front: in at 0.5 s, out at 1.5 s; rear: in at 1.7 s, out at 2.7 s): the tie to the front. A leaf
    at 0.7 m behind it: the front arm, spraying the first 0.5-1.0 s, then moving 0.2 m (2 √(0.2 / 2) = 0.632 s),
    would start at 1.632 s and end 0.232 s after the leaf leaves (at 1.9 s); the idle rear arm sprays it from
    2.1 s with 0.5 s to spare."""
    front, rear = arms_in_a_line(ARM, 2, gap=0.1)
    s = scheduler([front, rear])
    d0, d1 = s.update(0.0, crops_at([0.5, 0.7]), 0.5)
    assert (d0.crop_id, d0.arm, d0.kind) == (0, "a0", "assigned") and d0.spare == pytest.approx(0.5)
    assert "a0 +0.50 s, a1 +0.50 s" in d0.reason
    assert (d1.crop_id, d1.arm) == (1, "a1") and d1.spare == pytest.approx(0.5)
    assert "a0 -0.23 s" in d1.reason
    # A leaf at 0.3 m first seen when only 1.1 s is left before it leaves the front stretch: with the planner's
    # 1.2 s minimum window the front arm would not start it (0.5 s to spare all the same), the rear one can.
    s = scheduler([front, rear], min_window_time=1.2)
    (d,) = s.update(0.0, crops_at([0.3]), 0.5)
    assert d.arm == "a1" and d.spare == pytest.approx(0.5) and "a0 +0.50 s, but not free in time" in d.reason
    # nothing either arm could do (a 2.5 s spray in 2 s of stretch): recorded once, with the best time to spare
    s = scheduler([front, rear], spray_duration=2.5)
    (d,) = s.update(0.0, crops_at([0.5]), 0.5)
    assert d.arm == "" and d.kind == "unassigned" and d.spare == pytest.approx(-1.5)
    assert s.update(0.1, crops_at([0.5], 0.1, 0.5), 0.5) == []  # the same "none" is not said again


def test_a_crop_out_of_an_arms_reach_goes_to_one_that_reaches_it():
    near = SchedulerArm("near", lambda c: (-0.25, 0.25) if c.y > -0.4 else None, 2.0, 0.6)
    far = SchedulerArm("far", lambda c: (-0.85, -0.35), 2.0, 0.6)
    s = CropScheduler([near, far], SchedulerSettings(settle=0.0, min_window_time=0.0))
    (d,) = s.update(0.0, [SeenCrop(7, 0.5, -0.45, CROP_Z)], 0.5)
    assert d.arm == "far" and "near out of reach" in d.reason


# ------------------------------------------------------------------------------------------- online, ideal arms
def run_online(row, v, layout, settle=0.0, view=1.5, frame=1 / 15):
    """The crops revealed as a scene camera `view` m ahead would see them, an update per frame; each arm an ideal
    executor of the reference schedule: on its next assigned crop (PREPOSITION) as soon as free, spraying at the
    reference's start, RELEASE 0.5 s later. Returns ({crop: arm} sprayed, scheduler)."""
    s = scheduler(layout, settle=settle)
    names = [f"a{k}" for k in range(len(layout))]
    ref = {i: (f"a{a}", start) for i, a, start in reference_greedy(row, v, layout, settle=settle)}
    events = sorted({round(k * frame, 9) for k in range(int(15.0 / frame))} | {t for _, t in ref.values()})
    events = sorted(set(events) | {t + 0.5 for _, t in ref.values()})
    busy: dict[str, tuple[int, str]] = {}  # arm -> (crop, state)
    sprayed: dict[int, str] = {}
    for t in events:
        for arm in names:
            crop, state = busy.get(arm, (-1, "IDLE"))
            if state == "SPRAY" and t >= ref[crop][1] + 0.5 - 1e-9:
                s.report(arm, t, "RELEASE", crop, "sprayed")
                sprayed[crop] = arm
                busy[arm] = crop, state = (-1, "IDLE")
            if state == "IDLE":
                todo = [c for c in s.assigned(arm) if c not in sprayed]
                if todo:
                    crop = todo[0]
                    assert crop in ref and ref[crop][0] == arm, f"crop {crop} to {arm}, the reference: {ref.get(crop)}"
                    s.report(arm, t, "PREPOSITION", crop, "next crop")
                    busy[arm] = crop, state = (crop, "PREPOSITION")
            if state == "PREPOSITION" and t >= ref[crop][1] - 1e-9:
                s.report(arm, t, "SPRAY", crop, "converged")
                busy[arm] = (crop, "SPRAY")
        if abs(t / frame - round(t / frame)) < 1e-6:
            s.update(t, [c for c in crops_at(row, t, v) if c.x <= view], v)
    return sprayed, s


@pytest.mark.parametrize(("v", "settle"), [(0.25, 0.2), (0.5, 0.0), (0.5, 0.2), (0.75, 0.0)])
def test_online_with_ideal_arms_the_sprays_are_the_greedy_schedules(v, settle):
    rng = np.random.default_rng(int(v * 100 + settle * 10))
    row = list(np.sort(rng.uniform(0.6, 5.0, 10)))
    for layout in ([ARM], arms_in_a_line(ARM, 2)):
        sprayed, s = run_online(row, v, layout, settle)
        expected = {i: f"a{a}" for i, a in greedy_assignment(row, v, layout, settle=settle)}
        assert sprayed == expected
        assert all(d.kind in ("assigned", "unassigned") for d in s.decisions)  # nothing re-assigned: on time


# ------------------------------------------------------------------------------------------------ re-assignment
def two_arms(**changes) -> CropScheduler:
    return scheduler(arms_in_a_line(ARM, 2, gap=0.1), **changes)


def test_a_miss_reassigns_the_crop_to_the_other_arm_when_it_has_time():
    s = two_arms()
    (d,) = s.update(0.0, crops_at([0.5]), 0.5)
    assert d.arm == "a0"
    assert s.report("a0", 0.1, "PREPOSITION", 0, "next crop 0") == []
    assert s.report("a0", 0.5, "TARGET", 0, "in view") == []
    # at 0.8 s the crop is at 0.1 m: the rear arm has it from 1.7 s to 2.7 s, 0.5 s to spare
    (d,) = s.report("a0", 0.8, "ABORT", 0, "no convergence within 2.5 s")
    assert (d.arm, d.kind) == ("a1", "re-assigned") and d.spare == pytest.approx(0.5)
    assert "a0 missed it (aborted: no convergence within 2.5 s)" in d.reason
    assert s.assigned("a0") == [] and s.assigned("a1") == [0]
    # the front arm never gets it back, even idle with time
    s.report("a0", 0.9, "IDLE", -1, "no crop ahead")
    assert s.update(0.9, crops_at([0.5], 0.9, 0.5), 0.5) == [] and s.assignment == {0: "a1"}


def test_an_arm_going_on_to_another_crop_without_a_release_missed_the_first():
    """The planner publishes only a frame's last state: a skipped crop shows as the next one's PREPOSITION."""
    s = two_arms()
    s.update(0.0, crops_at([0.5, 1.5]), 0.5)
    assert s.assignment == {0: "a0", 1: "a0"}
    s.report("a0", 0.1, "PREPOSITION", 0)
    (d,) = s.report("a0", 0.6, "PREPOSITION", 1)
    assert (d.crop_id, d.arm) == (0, "a1") and "went on to crop 1 without spraying it" in d.reason
    assert s.report("a1", 1.0, "IDLE", -1) == []  # the rear arm idle: nothing to say about it


def test_a_miss_with_no_other_arm_in_time_leaves_the_crop_unassigned():
    s = two_arms(spray_duration=0.9)
    s.update(0.0, crops_at([0.5]), 0.5)
    s.report("a0", 0.2, "PREPOSITION", 0)
    s.report("a0", 0.5, "TARGET", 0)
    # at 2.6 s the crop is at -0.8 m, at the rear stretch's end: no time for a 0.9 s spray there
    (d,) = s.report("a0", 2.6, "ABORT", 0, "crop left the workspace")
    assert d.arm == "" and d.kind == "unassigned" and "a0 missed it (aborted: crop left the workspace)" in d.reason
    assert s.assignment == {}


def test_an_arm_that_falls_behind_loses_the_crop_to_one_with_time():
    """Crops at 0.5 and 1.5 m, both to the front arm (crop 1 from 2.5 s, out at 3.5 s; a tie with the rear arm).
    The front arm stays on crop 0 (TARGET, never sprayed); at crop 1's latest start on the front arm (3.5 s - the
    0.5 s minimum window) crop 1 goes to the rear arm (in at 3.7 s, out at 4.7 s: 0.5 s to spare)."""
    s = two_arms(min_window_time=0.5)
    s.update(0.0, crops_at([0.5, 1.5]), 0.5)
    assert s.assignment == {0: "a0", 1: "a0"}
    s.report("a0", 0.1, "PREPOSITION", 0)
    for k in range(1, 36):
        t = round(0.1 * k, 9)
        new = s.report("a0", t, "TARGET", 0) + s.update(t, crops_at([1.5], t, 0.5, ids=[1]), 0.5)
        if t < 3.0 - 1e-9:
            assert new == [], (t, new)
        elif new:
            break
    assert t == pytest.approx(3.0)
    (d,) = new
    assert (d.crop_id, d.arm, d.kind) == (1, "a1", "re-assigned") and d.spare == pytest.approx(0.5)
    assert "a0 fell behind (busy on crop 0 at the crop's latest start)" in d.reason
    assert s.assignment == {0: "a0", 1: "a1"}


def test_an_arm_whose_planner_starts_a_crop_of_another_arm_takes_it_and_a_second_starter_is_a_conflict():
    s = two_arms()
    s.update(0.0, crops_at([0.5, 0.7]), 0.5)
    assert s.assignment == {0: "a0", 1: "a1"}
    (d,) = s.report("a0", 0.2, "PREPOSITION", 1)  # the rear arm had not begun it
    assert (d.crop_id, d.arm, d.kind) == (1, "a0", "taken") and "was a1's" in d.reason
    assert s.assigned("a1") == []
    (d,) = s.report("a1", 0.3, "PREPOSITION", 1)
    assert (d.arm, d.kind) == ("a0", "conflict") and s.assignment[1] == "a0"


def test_bad_input_decides_nothing():
    s = two_arms()
    assert s.update(0.0, [SeenCrop(0, math.nan, ROW_Y, CROP_Z)], 0.5) == [] and s.rejected == 1
    assert s.update(0.1, crops_at([0.5]), None) == [] and s.assignment == {}  # no speed
    assert s.update(0.2, crops_at([0.5]), 0.0) == []  # standing
    assert s.update(0.3, crops_at([0.5]), -0.3) == []  # reversing
    assert s.update(0.4, crops_at([0.5]), math.nan) == []
    (d,) = s.update(0.5, crops_at([0.5]), 0.5)
    assert d.arm == "a0"
    # a miss while the speed is unknown: said at once, re-assigned once one is known
    s.report("a0", 0.6, "PREPOSITION", 0)
    s.update(0.7, crops_at([0.5]), None)
    (d,) = s.report("a0", 0.8, "ABORT", 0, "lost")
    assert d.arm == "" and "no platform speed" in d.reason
    (d,) = s.update(0.9, crops_at([0.5]), 0.5)
    assert d.arm == "a1" and d.kind == "re-assigned" and "a0 missed it" in d.reason
    # a crop seen only while the speed was unknown: its place along the row is a guess until seen again
    s.update(1.0, crops_at([2.0], ids=[9]), None)
    assert s.update(1.1, [], 0.5) == [] and 9 not in s.assignment
    (d,) = s.update(1.2, crops_at([1.9], ids=[9]), 0.5)
    assert d.crop_id == 9 and d.arm


def test_forgotten_once_past_every_arm_and_unseen():
    s = two_arms(forget_after=1.0)
    s.update(0.0, crops_at([0.5]), 0.5)
    s.report("a0", 0.1, "PREPOSITION", 0)
    s.report("a0", 0.5, "SPRAY", 0)
    s.report("a0", 1.0, "RELEASE", 0)
    assert s.assignment == {} and 0 in s.crops
    s.update(2.0, [], 0.5)
    assert 0 in s.crops  # still ahead of the rear stretch's end (x = -0.5 m)
    s.update(4.0, [], 0.5)
    assert 0 not in s.crops


# ------------------------------------------------------------------------------------------- random runs
STATES = ("IDLE", "PREPOSITION", "TARGET", "SPRAY", "RELEASE", "ABORT")
step = st.one_of(
    st.tuples(st.just("update"), st.floats(0.0, 0.3), st.sampled_from([0.5, 0.5, 0.3, None, 0.0])),
    st.tuples(st.just("report"), st.integers(0, 2), st.sampled_from(STATES), st.integers(-1, 9)),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    row=st.lists(st.floats(0.3, 4.0, allow_nan=False), min_size=1, max_size=10),
    steps=st.lists(step, max_size=60),
    mwt=st.sampled_from([0.0, 1.2]),
)
def test_never_one_crop_on_two_arms_and_the_decisions_account_for_every_assignment(row, steps, mwt):
    layout = arms_in_a_line(ARM, 3, gap=0.1)
    s = scheduler(layout, min_window_time=mwt, settle=0.2, forget_after=0.5)
    t, last, lost = 0.0, {}, {}  # last decision per crop; arms that missed a crop or fell behind on it
    for item in [("update", 0.0, 0.5), *steps]:
        if item[0] == "update":
            t += item[1]
            new = s.update(t, crops_at(row, t, 0.5), item[2])
        else:
            t += 0.05
            new = s.report(f"a{item[1]}", t, item[2], item[3], "random")
        for d in new:
            assert d.t == t
            cause = d.reason.split(": ", 1)[1].split(";", 1)[0]
            if d.kind in ("re-assigned", "unassigned") and (" missed it" in cause or " fell behind" in cause):
                lost.setdefault(d.crop_id, set()).add(cause.split(" ", 1)[0])
            if d.arm and d.kind not in ("taken", "conflict"):
                assert d.arm not in lost.get(d.crop_id, set()), d  # never back to an arm that gave it up
            if d.arm and d.kind in ("assigned", "re-assigned"):
                assert d.spare >= 0
            last[d.crop_id] = d.arm
        lists = [set(s.assigned(f"a{k}")) for k in range(3)]
        for i in range(3):
            for j in range(i + 1, 3):
                assert not lists[i] & lists[j], lists  # never one crop on two arms
        for cid, arm in s.assignment.items():
            assert last.get(cid) == arm  # every assignment is the last decision about the crop
        for cid, c in s.crops.items():
            if c.arm is None and not c.sprayed and cid in last:
                assert last[cid] == "", (cid, last[cid])


# ------------------------------------------------------------------------------------------- the node's files
def test_the_shipped_parameter_file_is_valid_and_the_rules_defaults_are_the_planners():
    from spray_core.config import describe, from_values, params_file_values
    from spray_planner.config import CropSchedulerConfig

    path = PACKAGE / "config" / "crop_scheduler.yaml"
    values = params_file_values(path, "crop_scheduler")
    # the file lists the node's own (tests/unit/test_config_files.py; the graph has the rest follow the planner's)
    from_values(CropSchedulerConfig, values, where=str(path))
    for s in describe(CropSchedulerConfig):
        assert s.description and "\n" not in s.description and len(s.text) < 200, s.name
    # the rule's defaults are the planner's where they mean the same
    from spray_planner.task_config import TaskConfig

    task, cfg = TaskConfig(), CropSchedulerConfig()
    assert cfg.schedule.spray_duration == task.spray_duration and cfg.schedule.min_window_time == task.min_window_time
    assert cfg.schedule.arm_accel == task.rendezvous_accel and cfg.schedule.arm_speed == task.preposition_speed
    assert cfg.joint_margin == task.joint_margin and cfg.default_diameter == task.default_diameter


def test_the_two_arm_robot_keeps_the_arms_stretches_of_the_row_apart():
    from spray_core.arm_model import ArmModel
    from spray_core.robot import RobotGeometry
    from spray_planner.crop_scheduler import stretch_from_window

    geometry = RobotGeometry.load("robot_two_arms.yaml")
    model = ArmModel()
    front, rear = (stretch_from_window(a.base_from_arm, 0.05, 2.8, 0.045, model) for a in geometry.arms)
    w_front, w_rear = front(SeenCrop(0, 0.0, ROW_Y, CROP_Z)), rear(SeenCrop(0, 0.0, ROW_Y, CROP_Z))
    # the one-arm stretch (-0.255, 0.255) moved with each mount, 0.475 m ahead and behind
    assert w_front == pytest.approx((0.22, 0.73), abs=0.011) and w_rear == pytest.approx((-0.73, -0.22), abs=0.011)
    for y in np.linspace(-0.40, -0.20, 5):
        for z in (0.0, 0.05, 0.10):
            a, b = front(SeenCrop(0, 0.0, y, z)), rear(SeenCrop(0, 0.0, y, z))
            if a is not None and b is not None:
                assert b[1] < a[0] - 0.3, (y, z, a, b)  # no crop ever in reach of both
