"""The spray task's state machine rules, with synthetic inputs (no simulator): the real arm on the robot and a
pinhole camera; features made with the camera model for a leaf under the nozzle."""

import numpy as np
import pytest

from spray_core.arm_model import ArmModel
from spray_core.camera import PinholeCamera
from spray_core.features import STATUS_OK, STATUS_TOUCHES_BORDER
from spray_core.robot import RobotGeometry
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.potential_field import PotentialFieldParams
from spray_planner.spray_task import (
    ABORT,
    PREPOSITION,
    RELEASE,
    SPRAY,
    TARGET,
    FeatureObservation,
    SprayTask,
    TaskConfig,
    TaskState,
)
from spray_planner.targeting import HEIGHT_FACTOR, desired_features

CAMERA = PinholeCamera(640, 480, 566.0, 566.0, 319.5, 239.5)
TOOL_YAW = 0.97  # the tool's heading in the arm frame that has the image top looking forward (+x of base_link)
ROW_Y, LEAF_Z, DIAMETER, RATIO = -0.30, 0.125, 0.045, 0.5
PERIOD = 1.0 / 30.0


@pytest.fixture(scope="module")
def robot_arm():
    return ArmOnRobot(ArmModel(), RobotGeometry.load().base_from_arm)


def make_task(robot_arm, **cfg):
    pf = PotentialFieldParams(
        visual_period=PERIOD,
        dof=3,
        fov_band=60.0,
        joint_band=0.1,
        fov_region=(60.0, CAMERA.width - 61.0, 60.0, CAMERA.height - 61.0),
    )
    return SprayTask(TaskConfig(**cfg), robot_arm, CAMERA, pf, tool_yaw=TOOL_YAW)


def spray_pose_q(robot_arm, x):
    """Joints with the nozzle at its spray pose over a leaf at (x, ROW_Y, LEAF_Z)."""
    return robot_arm.ik((x, ROW_Y, LEAF_Z + HEIGHT_FACTOR * DIAMETER), TOOL_YAW)


def matched_features(t, status=STATUS_OK):
    """What the hand camera sees of the leaf with the nozzle at its spray pose: s = s*."""
    enclosing = CAMERA.fx / HEIGHT_FACTOR  # the leaf's diameter at depth 2.8 d
    s = desired_features(CAMERA, DIAMETER, RATIO)
    return FeatureObservation(t, status, s, enclosing)


def test_nozzle_opens_only_in_spray_with_fresh_valid_features(robot_arm):
    task = make_task(robot_arm, converge_frames=3)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    still = np.zeros(3)
    states = []
    t = 0.0
    for _ in range(6):
        d = task.step(t, matched_features(t), q, still)
        states.append(d.state)
        assert d.nozzle_open == (d.state == SPRAY)
        t += PERIOD
    assert states[0] == TARGET  # selected, pre-positioning, and the leaf in view at its predicted pixel
    assert SPRAY in states
    # Spraying: a blob cut by the image border keeps the nozzle closed and ends the spray.
    d = task.step(t, matched_features(t, STATUS_TOUCHES_BORDER), q, still)
    assert not d.nozzle_open and d.state == ABORT
    assert task.crops[1].outcome == "aborted: lost target"


def test_stale_features_close_the_nozzle(robot_arm):
    task = make_task(robot_arm, converge_frames=1)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    t = 0.0
    for _ in range(3):
        d = task.step(t, matched_features(t), q, np.zeros(3))
        t += PERIOD
    assert d.state == SPRAY and d.nozzle_open
    stale = matched_features(t - 2 * task.cfg.feature_max_age)
    d = task.step(t, stale, q, np.zeros(3))
    assert not d.nozzle_open and d.state == ABORT


def test_a_full_spray_releases_the_crop_as_sprayed(robot_arm):
    task = make_task(robot_arm, converge_frames=1, spray_duration=0.2)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    t, seen = 0.0, []
    while t < 0.5:
        d = task.step(t, matched_features(t), q, np.zeros(3))
        seen += [state for state, _, _ in d.events]
        t += PERIOD
    assert RELEASE in seen
    assert task.crops[1].outcome == "sprayed"
    assert [o[:2] for o in task.outcomes] == [(1, "sprayed")]


def test_the_arm_turns_to_the_next_crop_as_the_spray_ends(robot_arm):
    """A twist acts a latency after its frame, as the nozzle's closing does: the frames within `release_lead` of
    the spray's end already send the rendezvous with the next crop, the nozzle still open; the frame the spray
    ends on releases the crop and pre-positions for the next one, nozzle closed. Without a next crop the servo
    goes on to the end (the arm stays on the leaf) and the task goes IDLE with a zero twist."""
    q = spray_pose_q(robot_arm, 0.0)
    R_cam = robot_arm.camera_in_base(q)[:3, :3]

    def run(crops, **cfg):
        task = make_task(robot_arm, converge_frames=1, spray_duration=0.2, **cfg)
        task.update_crops(crops, 0.0)
        t, log = 0.0, []
        for _ in range(12):
            d = task.step(t, matched_features(t), q, np.zeros(3))
            log.append((t, d, R_cam @ np.asarray(d.twist)[:3]))
            t += PERIOD
        return task, log

    task, log = run([(1, (0.0, ROW_Y, LEAF_Z), DIAMETER), (2, (0.25, ROW_Y, LEAF_Z), DIAMETER)], release_lead=0.05)
    start = next(t for t, d, _ in log if d.state == SPRAY)
    end = next(k for k, (_, d, _) in enumerate(log) if RELEASE in [s for s, _, _ in d.events])
    for t, d, v in log[:end]:
        if t < start:
            continue
        assert d.state == SPRAY and d.nozzle_open and d.crop_id == 1
        if t + 0.05 < start + 0.2:  # on the leaf: the servo holds the nozzle over it (s = s*)
            assert np.linalg.norm(v) < 0.02
        else:  # on the way to crop 2, forward along the row
            assert v[0] > 0.1 and v[0] > 3 * abs(v[1])
    leads = [t for t, d, _ in log[:end] if d.state == SPRAY and t + 0.05 >= start + 0.2]
    assert len(leads) == 2  # the frames 0.05 s before the end, the last at 0.033 s
    _, d, v = log[end]
    assert d.state == PREPOSITION and d.crop_id == 2 and not d.nozzle_open and v[0] > 0.1
    assert task.crops[1].outcome == "sprayed"

    task, log = run([(1, (0.0, ROW_Y, LEAF_Z), DIAMETER)], release_lead=0.05)
    end = next(k for k, (_, d, _) in enumerate(log) if RELEASE in [s for s, _, _ in d.events])
    assert all(np.linalg.norm(v) < 0.02 for _, d, v in log[: end + 1])
    assert log[end][1].state == "IDLE" and not log[end][1].nozzle_open
    assert task.crops[1].outcome == "sprayed"


def test_a_spray_thrown_off_the_leaf_closes_the_nozzle_and_the_leaf_is_sprayed_anew(robot_arm):
    """respray_px 20: a jolt that puts the centroid 30 px from s* mid-spray closes the nozzle at that frame and
    sends the task back to TARGET; once the leaf is back under the nozzle and at rest (on the frame it jumps back
    the stopping test sees it rushing through s*) a whole new spray follows, and the crop is sprayed. After
    max_sprays a jolt no longer interrupts (the last spray runs its course); respray_px 0: the spray goes on
    whatever the error."""
    q = spray_pose_q(robot_arm, 0.10)

    def run(jolt_frames, time_left=None, **cfg):
        task = make_task(robot_arm, converge_frames=1, spray_duration=0.2, converge_rate_px=0.0, **cfg)
        task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
        if time_left is not None:  # the crop's time left in its window (the platform here stands still: inf)
            task.memory.time_left = lambda *args, **kwargs: time_left
        t, log, passed = 0.0, [], []
        for k in range(40):
            obs = matched_features(t)
            if k in jolt_frames:
                obs = _shifted(obs, (0.0, 30.0, 0.0))
            d = task.step(t, obs, q, np.zeros(3))
            log.append((k, d.state, d.nozzle_open))
            passed += [state for state, _, _ in d.events]
            assert d.nozzle_open == (d.state == SPRAY)
            t += PERIOD
        task.passed = passed  # every state entered, the ones a frame passed through included
        return task, log

    task, log = run({3}, respray_px=20.0)
    assert [s for k, s, _ in log[:4]] == [SPRAY, SPRAY, SPRAY, TARGET]  # closed on the jolted frame itself
    assert not log[3][2]
    assert log[4][1] == TARGET and log[5][1] == SPRAY and RELEASE in task.passed
    assert task.crops[1].outcome == "sprayed"
    # every spray interrupted while allowed (max_sprays 2: one re-spray), then the last one runs through its jolts
    task, log = run({3, 6, 8}, respray_px=20.0, max_sprays=2)
    assert [s for k, s, _ in log[:9]] == [SPRAY, SPRAY, SPRAY, TARGET, TARGET, SPRAY, SPRAY, SPRAY, SPRAY]
    # off: the spray is not interrupted
    task, log = run({3}, respray_px=0.0)
    assert [s for k, s, _ in log[:4]] == [SPRAY, SPRAY, SPRAY, SPRAY]
    # without the time for another spray (0.45 s left < the 0.2 s spray + the 0.3 s hurry time): given up at once
    task, log = run({3}, time_left=0.45, respray_px=20.0, min_window_time=0.0, acquire_deadline=0.0)
    assert [s for k, s, _ in log[:3]] == [SPRAY, SPRAY, SPRAY] and not log[3][2]
    assert task.crops[1].outcome == "aborted: off the leaf"


@pytest.mark.parametrize("weight", [0.0, 0.7, 1.0])
def test_s_star_blends_the_scene_and_the_eye_in_hand_diameter(robot_arm, weight):
    """The scene camera says the leaf is 15 % larger than it is; the hand camera, at the spray pose over the
    true leaf, images its diameter at depth z_camera − z_leaf = 2.8 d: s* is set by (1 − w)·d_scene + w·d_hand,
    which is the true d for w = 1."""
    task = make_task(robot_arm, converge_frames=30, hand_diameter_weight=weight)
    q = spray_pose_q(robot_arm, 0.10)
    d_scene = 1.15 * DIAMETER
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), d_scene)], 0.0)
    t, d = 0.0, None
    for _ in range(4):
        d = task.step(t, matched_features(t), q, np.zeros(3))
        t += PERIOD
    assert d.state == TARGET
    blended = (1.0 - weight) * d_scene + weight * DIAMETER
    assert np.allclose(d.s_star, desired_features(CAMERA, blended, RATIO), atol=1e-6)
    if weight == 1.0:
        assert np.allclose(d.s_star, matched_features(t).s, atol=1e-6)  # the nozzle is over the centroid


@pytest.mark.parametrize(
    "y, z", [(ROW_Y, LEAF_Z + HEIGHT_FACTOR * DIAMETER), (-0.25, 0.20), (-0.35, 0.30), (-0.30, 0.05), (-0.9, 0.2)]
)
def test_reachable_window_matches_a_scalar_ik_sweep(robot_arm, y, z):
    """The vectorized window against its definition: the longest run of the 5 mm sweep where the scalar IK
    reaches the point with the joints `margin` inside their range (and None where nothing is reachable)."""
    from spray_planner.arm_bridge import WINDOW_SWEEP_X

    margin = 0.05
    ok = [robot_arm.reachable((x, y, z), TOOL_YAW, margin) for x in WINDOW_SWEEP_X]
    runs, start = [], None
    for i, flag in enumerate([*ok, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((start, i - 1))
            start = None
    window = robot_arm.reachable_window(y, z, TOOL_YAW, margin)
    if not runs:
        assert window is None
        return
    i0, i1 = max(runs, key=lambda r: r[1] - r[0])
    assert window == (pytest.approx(WINDOW_SWEEP_X[i0]), pytest.approx(WINDOW_SWEEP_X[i1]))


def test_tracking_velocities_move_the_nozzle_with_the_crop(robot_arm):
    """Against finite differences of the forward kinematics: the joints moved at the tracking velocities for a
    short dt carry the nozzle −v·dt along base_link x, nothing across or up, and keep the tool's yaw."""
    z = LEAF_Z + HEIGHT_FACTOR * DIAMETER
    dt, v = 1e-5, 0.4
    for x in (-0.15, 0.0, 0.12):
        q = robot_arm.ik((x, ROW_Y, z), TOOL_YAW)
        qd = robot_arm.tracking_velocities(q, v)
        moved = robot_arm.nozzle_in_base(q + qd * dt)[:3, 3] - robot_arm.nozzle_in_base(q)[:3, 3]
        assert moved == pytest.approx([-v * dt, 0.0, 0.0], abs=1e-3 * v * dt)
        assert robot_arm.tool_yaw_in_arm(q + qd * dt) == pytest.approx(robot_arm.tool_yaw_in_arm(q), abs=1e-12)
        # linear in the speed
        assert robot_arm.tracking_load(q, 2 * v) == pytest.approx(2 * robot_arm.tracking_load(q, v), rel=1e-9)


def test_tracking_window_is_the_part_of_the_reachable_window_the_joints_can_follow_the_crop_over(robot_arm):
    """At a crawl the joints follow the crop over the whole reachable window; faster, over a stretch of it whose
    every point is within the speed limits; at 0.70 m/s over no stretch a 0.5 s spray needs (0.35 m): the
    arm's limit, not the controller's (docs/RESULTS.md §11)."""
    from spray_planner.arm_bridge import WINDOW_SWEEP_X

    z, margin = LEAF_Z + HEIGHT_FACTOR * DIAMETER, 0.05
    reach = robot_arm.reachable_window(ROW_Y, z, TOOL_YAW, margin)
    assert robot_arm.tracking_window(ROW_Y, z, TOOL_YAW, margin, 0.05) == reach
    lo, hi = robot_arm.tracking_window(ROW_Y, z, TOOL_YAW, margin, 0.45)
    assert reach[0] <= lo < hi <= reach[1] and hi - lo < reach[1] - reach[0]
    for x in WINDOW_SWEEP_X[(WINDOW_SWEEP_X >= lo) & (WINDOW_SWEEP_X <= hi)]:
        assert robot_arm.tracking_load(robot_arm.ik((x, ROW_Y, z), TOOL_YAW), 0.45) <= 1.0
    for y, zz in ((ROW_Y, z), (-0.25, 0.20), (-0.35, 0.30), (-0.28, 0.25)):
        fast = robot_arm.tracking_window(y, zz, TOOL_YAW, margin, 0.70)
        assert fast is None or fast[1] - fast[0] < 0.70 * 0.5


def test_crop_without_enough_window_left_is_not_started(robot_arm):
    task = make_task(robot_arm, min_window_time=1.2)
    v = np.array([0.3, 0.0, 0.0])
    window = task.memory.window(task_crop(task, 1, 0.0))
    # 0.9 s of window left at 0.3 m/s: not worth starting; a crop further up the row is.
    task.update_crops(
        [(1, (window[0] + 0.27, ROW_Y, LEAF_Z), DIAMETER), (2, (window[0] + 0.50, ROW_Y, LEAF_Z), DIAMETER)], 0.0
    )
    d = task.step(0.0, None, spray_pose_q(robot_arm, 0.0), v)
    assert d.state == PREPOSITION and d.crop_id == 2


def task_crop(task, cid, x):
    task.update_crops([(cid, (x, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    crop = task.crops.pop(cid)
    return crop


def test_crop_not_in_view_by_the_acquire_deadline_is_skipped_with_its_reason(robot_arm):
    task = make_task(robot_arm, min_window_time=1.2, acquire_deadline=1.0)
    v = np.array([0.3, 0.0, 0.0])
    window = task.memory.window(task_crop(task, 1, 0.0))
    task.update_crops(
        [(1, (window[0] + 0.3 * 1.25, ROW_Y, LEAF_Z), DIAMETER), (2, (window[0] + 0.3 * 2.5, ROW_Y, LEAF_Z), DIAMETER)],
        0.0,
    )
    q = spray_pose_q(robot_arm, 0.0)
    d = task.step(0.0, None, q, v)
    assert d.state == PREPOSITION and d.crop_id == 1
    d = task.step(0.2, None, q, v)  # 1.05 s left: still going for it
    assert d.crop_id == 1 and d.state == PREPOSITION
    d = task.step(0.3, None, q, v)  # 0.95 s left and not in view: skipped, the next crop is taken
    assert task.crops[1].outcome == "skipped: cannot be finished in the window"
    assert (ABORT, d.events[0][1], 1) == d.events[0] and "cannot be finished" in d.events[0][1]
    assert d.state == PREPOSITION and d.crop_id == 2
    assert not d.nozzle_open


def test_in_flight_is_the_measured_velocity_plus_the_changes_not_yet_acting(robot_arm):
    """Analytic: latency 0.1 s, commands v1 at t = 0 (acting from 0.1 s) and v2 at 0.05 s; at t = 0.1 s the
    camera goes on at its measured v0 and changes by v2 − v1 for the last 0.05 s of the coming 0.1 s."""
    approach = make_task(robot_arm, latency=0.1).approach
    v0, v1, v2 = np.array([0.1, 0.0, 0.0]), np.array([0.2, 0.1, 0.0]), np.array([-0.3, 0.1, 0.05])
    approach.sent.extend([(0.0, v1), (0.05, v2)])
    approach.v_now = v0
    np.testing.assert_allclose(approach.in_flight(0.1), v0 * 0.1 + 0.05 * (v2 - v1), atol=1e-12)
    approach.v_now = None  # no joint velocity: the command acting now stands for it
    np.testing.assert_allclose(approach.in_flight(0.1), v1 * 0.1 + 0.05 * (v2 - v1), atol=1e-12)
    assert not np.any(make_task(robot_arm, latency=0.0).approach.in_flight(0.1))


def test_rendezvous_meets_the_crop_moving_with_it_through_a_delayed_arm(robot_arm):
    """A nozzle that follows the commanded velocity `latency` s late, with 1.8 m/s² at most (the arm along the
    row), starting at the back of the window: it meets a crop coming at 0.3 m/s and is then over it (< 5 mm)
    moving with it (< 10 mm/s), without overshooting it by more than 1 cm; it never commands more than the
    speed bound."""
    latency, accel, dt = 0.075, 1.8, PERIOD
    task = make_task(robot_arm, latency=latency, min_window_time=0.0, acquire_deadline=0.0)
    v_platform = np.array([0.3, 0.0, 0.0])
    lift = HEIGHT_FACTOR * DIAMETER
    crop0 = np.array([0.6, ROW_Y, LEAF_Z])
    task.update_crops([(1, crop0, DIAMETER)], 0.0)
    p = np.array([-0.15, ROW_Y, LEAF_Z + lift])
    v = np.zeros(3)
    queue, t, overshoot, errors = [], 0.0, 0.0, []
    while t < 2.0:
        q = robot_arm.ik(p, TOOL_YAW)
        J = robot_arm.arm.reduced_camera_jacobian(q, reference="camera")[:3, :3]
        R = robot_arm.camera_in_base(q)[:3, :3]
        d = task.step(t, None, q, v_platform, R.T @ v)
        cmd = R @ d.twist[:3]
        assert np.linalg.norm(cmd) <= task.cfg.preposition_speed + 1e-9 and d.state == PREPOSITION
        assert J.shape == (3, 3)
        queue.append((t + latency, cmd))
        for _ in range(10):  # the arm at 300 Hz
            t += dt / 10
            target = next((c for tc, c in reversed(queue) if tc <= t), np.zeros(3))
            v = v + np.clip(target - v, -accel * dt / 10, accel * dt / 10)
            p = p + v * dt / 10
        crop = crop0 - v_platform * t + [0.0, 0.0, lift]
        overshoot = max(overshoot, p[0] - crop[0])
        errors.append((t, np.linalg.norm(p - crop), np.linalg.norm(v + v_platform)))
    late = [(e, w) for tt, e, w in errors if tt > 1.6]
    assert max(e for e, _ in late) < 0.005 and max(w for _, w in late) < 0.010, late[-1]
    assert overshoot < 0.01


def test_an_error_swinging_through_zero_is_no_convergence(robot_arm):
    """The centroid within converge_px of s* but moving 6 px per frame does not start the spray; at rest it
    does (converge_rate_px 4)."""
    task = make_task(robot_arm, converge_frames=2, converge_rate_px=4.0, converge_stop_accel=0.0)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    t, states = 0.0, []
    for k in range(8):  # swinging: -6, 0, +6, 0, -6 ... px in u
        f = matched_features(t)
        f.s[0] += 6.0 * [-1, 0, 1, 0][k % 4]
        states.append(task.step(t, f, q, np.zeros(3)).state)
        t += PERIOD
    assert SPRAY not in states and states[-1] == TARGET
    for _ in range(3):
        states.append(task.step(t, matched_features(t), q, np.zeros(3)).state)
        t += PERIOD
    assert states[-1] == SPRAY


@pytest.mark.parametrize("stop_accel", [0.0, 1.2])
def test_the_spray_starts_once_the_centroid_would_come_to_rest_within_the_tolerance(robot_arm, stop_accel):
    """converge_stop_accel 1.2 m/s² (≈ 6 px per frame² at the spray height): closing on s* at 10 px per frame
    from 8 px away, the arm braking there stops within the 12 px tolerance, so the spray starts on that frame
    (the 4 px-per-frame rate test waits); swinging through s* at 16 px per frame it would stop 23 px beyond it,
    and neither rule sprays (a 12 px tolerance here: at the default 16 px the second frame, 14 px off, is inside it)."""
    q = spray_pose_q(robot_arm, 0.10)

    def states(errors):
        task = make_task(robot_arm, converge_px=12.0, converge_frames=1, converge_stop_accel=stop_accel)
        task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
        out = []
        for k, e in enumerate(errors):
            out.append(task.step(k * PERIOD, _shifted(matched_features(k * PERIOD), (e, 0.0, 0.0)), q, np.zeros(3)))
        return [d.state for d in out]

    closing = states([-30.0, -18.0, -8.0])
    assert closing[:2] == [TARGET, TARGET]
    assert closing[2] == (SPRAY if stop_accel else TARGET)
    assert states([-30.0, -14.0, 2.0]) == [TARGET, TARGET, TARGET]


def test_after_a_cut_spray_the_stopping_test_sees_the_last_frames_not_the_ones_before_the_spray(robot_arm):
    """A jolt throws the centroid 30 px off mid-spray (the nozzle closes); the next frame it is back at 6 px,
    still rushing through s* at 24 px per frame: braked at 1.2 m/s² (~6 px per frame²) it would stop ~40 px
    beyond, so the spray does not start again there. Measured against the frame before the first spray (at rest
    on s*), as it was, that frame looked like a centroid drifting 6 px per frame, stopping within the tolerance,
    and the spray restarted on the swing."""
    q = spray_pose_q(robot_arm, 0.10)
    task = make_task(robot_arm, converge_frames=1, respray_px=20.0)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    shifts = [0.0, 0.0, 0.0, 30.0, 6.0, 0.0, 0.0, 0.0]  # on s*, SPRAY, ..., the jolt, the swing back, at rest
    states = [
        task.step(k * PERIOD, _shifted(matched_features(k * PERIOD), (e, 0.0, 0.0)), q, np.zeros(3)).state
        for k, e in enumerate(shifts)
    ]
    assert states[1] == SPRAY and states[3] == TARGET  # sprayed, then cut by the jolt
    assert states[4] == TARGET  # the swing back through s* starts nothing
    assert SPRAY in states[5:]  # at rest on s* it sprays again


def _shifted(obs, ds):
    return FeatureObservation(obs.stamp, obs.status, obs.s + np.asarray(ds, dtype=float), obs.enclosing_diameter)


def test_a_leaf_still_cut_by_the_border_is_met_by_the_rendezvous_not_the_servo(robot_arm):
    """While the leaf sweeps into view its blob is cut by the image border and its moments are biased (the
    visible part's centroid, a fraction of the size): the task is in TARGET with the nozzle closed and goes on
    with the rendezvous, whatever the cut blob's moments; once the leaf is wholly in view the servo acts on its
    features."""
    v_platform = np.array([0.275, 0.0, 0.0])
    q = spray_pose_q(robot_arm, 0.10)

    def first_sight():
        task = make_task(robot_arm, min_window_time=0.0, acquire_deadline=0.0)
        task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
        d = task.step(0.0, matched_features(0.0, STATUS_TOUCHES_BORDER), q, v_platform)
        assert d.state == TARGET and not d.nozzle_open
        return task

    cut = matched_features(PERIOD, STATUS_TOUCHES_BORDER)
    d1 = first_sight().step(PERIOD, cut, q, v_platform)
    d2 = first_sight().step(PERIOD, _shifted(cut, (0.0, -80.0, -60.0)), q, v_platform)
    assert d1.state == d2.state == TARGET and not (d1.nozzle_open or d2.nozzle_open)
    np.testing.assert_allclose(d1.twist, d2.twist, atol=1e-12)
    # the rendezvous' twist: what a task that has not seen the leaf yet commands
    twin = make_task(robot_arm, min_window_time=0.0, acquire_deadline=0.0)
    twin.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    twin.step(0.0, None, q, v_platform)
    d0 = twin.step(PERIOD, None, q, v_platform)
    assert d0.state == PREPOSITION
    np.testing.assert_allclose(d1.twist, d0.twist, atol=1e-12)
    # wholly in view: the servo, which answers the features
    whole = matched_features(PERIOD)
    d3 = first_sight().step(PERIOD, whole, q, v_platform)
    d4 = first_sight().step(PERIOD, _shifted(whole, (0.0, -80.0, -60.0)), q, v_platform)
    assert d3.state in (TARGET, SPRAY) and d4.state == TARGET  # (s = s*: converged at once)
    assert np.linalg.norm(d3.twist[:3] - d4.twist[:3]) > 0.05


def test_the_measured_aim_is_the_spray_pose_over_the_leaf_the_hand_camera_sees(robot_arm):
    """Back-projected from the centroid pixel at the leaf's depth, lifted by k·d: projecting it back (without the
    lift) gives the pixel again, and with s = s* at the spray pose it is the nozzle itself; carried on with the
    crop's velocity over the latency and the features' age."""
    task = make_task(robot_arm, latency=0.075)
    q = spray_pose_q(robot_arm, 0.10)
    obs = matched_features(1.0)
    depth = CAMERA.fx * DIAMETER / obs.enclosing_diameter  # 2.8 d
    still, v_platform = np.zeros(3), np.array([0.3, 0.0, 0.0])
    aim = task.approach.measured_aim(obs.s, depth, DIAMETER, obs.stamp, 1.0, q, still)
    np.testing.assert_allclose(aim, robot_arm.nozzle_in_base(q)[:3, 3], atol=1e-3)
    shifted = obs.s + [25.0, -80.0, 0.0]
    aim = task.approach.measured_aim(shifted, depth, DIAMETER, obs.stamp, 1.0, q, still)
    leaf = aim - [0.0, 0.0, HEIGHT_FACTOR * DIAMETER]
    p_cam = (np.linalg.inv(robot_arm.camera_in_base(q)) @ np.append(leaf, 1.0))[:3]
    np.testing.assert_allclose(CAMERA.project(p_cam[None, :])[0], shifted[:2], atol=1e-6)
    moved = task.approach.measured_aim(shifted, depth, DIAMETER, obs.stamp - 0.02, 1.0, q, v_platform)
    np.testing.assert_allclose(moved - aim, -v_platform * (0.02 + 0.075), atol=1e-12)


def test_the_rendezvous_goes_on_in_target_until_the_hand_over_then_the_servo_for_good(robot_arm):
    """handover_px 20: a whole leaf 80 px from s* gets the rendezvous' twist towards the spray pose the hand
    camera sees (nozzle closed, TARGET); once within 20 px the servo's, and from then on the servo's even if the
    error grows again. Off (0): the servo from the first whole view."""
    v_platform = np.array([0.275, 0.0, 0.0])
    q = spray_pose_q(robot_arm, 0.10)

    def task_in_view(**cfg):
        task = make_task(robot_arm, min_window_time=0.0, acquire_deadline=0.0, **cfg)
        task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
        return task

    far = _shifted(matched_features(0.0), (0.0, -80.0, 0.0))
    task = task_in_view(handover_px=20.0)
    d = task.step(0.0, far, q, v_platform)
    assert d.state == TARGET and not d.nozzle_open and task._handing_over and d.plan is None
    depth = task.target.depth(far.enclosing_diameter)
    aim = task.approach.measured_aim(far.s, depth, task.target.diameter, 0.0, 0.0, q, v_platform)
    reference = task_in_view(handover_px=20.0)
    reference.approach.sent, reference.approach.v_now = task.approach.sent.copy(), None
    reference.approach.sent.pop()
    np.testing.assert_allclose(d.twist, reference.approach.meet(aim, reference.crops[1], 0.0, q, v_platform))
    servo_only = task_in_view(handover_px=0.0).step(0.0, far, q, v_platform)
    assert servo_only.state == TARGET and np.linalg.norm(servo_only.twist[:3] - d.twist[:3]) > 0.01
    # within 20 px: the servo takes over, for good
    near = _shifted(matched_features(PERIOD), (0.0, -15.0, 0.0))
    d = task.step(PERIOD, near, q, v_platform)
    assert not task._handing_over and d.plan is not None  # the potential field's plan, made from here
    d = task.step(2 * PERIOD, _shifted(matched_features(2 * PERIOD), (0.0, -80.0, 0.0)), q, v_platform)
    assert not task._handing_over and d.state == TARGET


# --------------------------------------------------------------------------------------------- bad input
def _spraying_task(robot_arm):
    task = make_task(robot_arm, converge_frames=1)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER), (2, (0.30, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    t = 0.0
    for _ in range(3):
        d = task.step(t, matched_features(t), q, np.zeros(3))
        t += PERIOD
    assert d.state == SPRAY and d.nozzle_open
    return task, q, t


@pytest.mark.parametrize(
    "field, value",
    [
        ("enclosing_diameter", float("inf")),
        ("enclosing_diameter", 1e-300),
        ("xg", 1e300),
        ("size", float("nan")),
        ("size", 0.0),
    ],
)
def test_a_bad_feature_field_is_rejected_and_never_planned_on(robot_arm, field, value):
    """One bad field used to poison the target: inf made planning fail every frame, 1e-300 kept the size from
    converging (and the settled rule sprayed 0.23-0.31 d off), xg = yg = 1e300 passed as valid while spraying."""
    task, q, t = _spraying_task(robot_arm)
    f = matched_features(t)
    if field == "enclosing_diameter":
        f.enclosing_diameter = value
    else:
        f.s[{"xg": 0, "size": 2}[field]] = value
        if field == "xg":
            f.s[1] = value
    d = task.step(t, f, q, np.zeros(3))
    assert task.input_errors == 1 and task.last_input_error
    assert not d.nozzle_open and d.state == ABORT and task.crops[1].outcome == "aborted: lost target"
    assert np.all(np.isfinite(d.twist))


def test_feature_checks_follow_the_camera():
    ok = matched_features(0.0)
    ok.check(CAMERA)
    FeatureObservation(0.0, 1, np.full(3, np.nan), 0.0).check(CAMERA)  # NO_TARGET carries nothing to check
    for s, e in (
        ((700.0, 200.0, 30.0), 200.0),
        ((300.0, -1.0, 30.0), 200.0),
        ((300.0, 200.0, 30.0), 0.5),
        ((300.0, 200.0, 5000.0), 200.0),
    ):
        with pytest.raises(ValueError):
            FeatureObservation(0.0, STATUS_OK, np.array(s), e).check(CAMERA)
    with pytest.raises(ValueError, match="status"):
        FeatureObservation(0.0, 7, ok.s, ok.enclosing_diameter).check(CAMERA)


def test_a_planning_failure_aborts_the_crop_and_the_next_one_is_taken(robot_arm):
    task, q, t = _spraying_task(robot_arm)
    d = task.fail(t, "singular matrix")
    assert d.state == ABORT and not d.nozzle_open and not np.any(d.twist)
    assert task.crops[1].outcome.startswith("aborted: planning failed")
    d = task.step(t + PERIOD, None, q, np.zeros(3))
    assert d.state == PREPOSITION and d.crop_id == 2 and not d.nozzle_open


@pytest.mark.parametrize("offset_px, size_error", [(30.0, 0.0), (10.0, 0.10)])
def test_the_settled_rule_never_opens_the_nozzle_outside_the_tolerances(robot_arm, offset_px, size_error):
    """A servo that has stopped improving (the baseline's steady lag, a leaf held off by a constraint) used to
    spray with the centroid up to 60 px (about 0.3 d) off and any size error; now only within the spray's
    tolerances: 0.1 d at the spray height (fx 0.1/2.8 = 20 px here) and the height's 5 %."""
    task = make_task(robot_arm, converge_px=5.0, converge_size=0.01)
    q = spray_pose_q(robot_arm, 0.10)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    t, states = 0.0, []
    for _ in range(20):  # still, off by the same amount every frame: settled, but outside the tolerance
        f = matched_features(t)  # the leaf imaged larger (size and diameter): the nozzle too low
        f.s[0] += offset_px
        f.s[2] *= 1.0 + size_error
        f.enclosing_diameter *= 1.0 + size_error
        states.append(task.step(t, f, q, np.zeros(3)).state)
        t += PERIOD
    assert SPRAY not in states
    t, states = 0.0, []
    task = make_task(robot_arm, converge_px=5.0, converge_size=0.01)
    task.update_crops([(1, (0.10, ROW_Y, LEAF_Z), DIAMETER)], 0.0)
    for _ in range(20):  # within the tolerances (15 px, 2 %): the settled rule sprays
        f = matched_features(t)
        f.s[0] += 15.0
        f.s[2] *= 1.02
        f.enclosing_diameter *= 1.02
        states.append(task.step(t, f, q, np.zeros(3)).state)
        t += PERIOD
    assert SPRAY in states


def test_the_measured_latency_replaces_the_configured_one():
    task = make_task_plain(latency=0.075)
    assert task.latency == 0.075
    task.measured_latency = 0.046
    assert task.latency == 0.046
    off = make_task_plain(latency=0.075, measure_latency=False)
    off.measured_latency = 0.046
    assert off.latency == 0.075
    none = make_task_plain(latency=0.0)  # the prediction switched off stays off
    none.measured_latency = 0.046
    assert none.latency == 0.0


def make_task_plain(**cfg):
    return make_task(ArmOnRobot(ArmModel(), RobotGeometry.load().base_from_arm), **cfg)


def test_the_states_are_the_strings_of_the_task_state_message():
    """SprayTaskState.state, the bags and the evaluator carry the states as these strings."""
    assert [str(state) for state in TaskState] == ["IDLE", "PREPOSITION", "TARGET", "SPRAY", "RELEASE", "ABORT"]
    assert TARGET == "TARGET" and f"{SPRAY:<6}|" == "SPRAY |" and {"ABORT": 1}[ABORT] == 1
