"""The driver core (spray_arm_driver.velocity_filter): joint limits, singularities, watchdog, bad twists, accelerations.

The references are independent of the code under test: a joint trajectory integrated from the outputs (q += qd h),
the Pinocchio Jacobian's SVD, and the analytic deceleration time max_i |qd_i| / QDD_MAX[i].
"""

import math

import numpy as np
import pytest

from spray_arm_driver.velocity_filter import (
    DriverConfig,
    DriverStatus,
    VelocityDriver,
    joint_limit_caps,
    no_faster,
    rate_limit,
)
from spray_core.arm_model import CAMERA_FRAME, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, ArmModel
from spray_core.errors import InvalidInputError, StaleInputError

H = 0.01
Q_MID = np.array([-0.6, -1.0, 1.45, 0.2])
ARM = ArmModel()
# These tests integrate the outputs at once (q += qd h): for that plant the Jacobian belongs at the measured joints.
UNDELAYED = DriverConfig(jacobian_lookahead=0.0, backend_watchdog=0.0, measure_delay=False)


def six(v4):
    """(vx, vy, vz, wz) -> (vx, vy, vz, 0, 0, wz)."""
    return np.array([v4[0], v4[1], v4[2], 0.0, 0.0, v4[3]])


def check_acceleration(qd_prev, qd, dt, period=H, timeout=0.05):
    h = min(max(dt, period), max(2 * period, timeout))
    assert np.all(np.abs(qd - qd_prev) <= QDD_MAX * h + 1e-9), (qd_prev, qd, dt)


# --------------------------------------------------------------------------------------------- joint limits
@pytest.mark.parametrize("joint", range(4))
@pytest.mark.parametrize("direction", [+1, -1])
def test_pushing_a_joint_into_its_limit_never_passes_it(joint, direction):
    """A planner that keeps asking for full speed of one joint into its limit: the integrated joint stops at the
    stop margin, never past it, and every step keeps the acceleration bound."""
    driver = VelocityDriver(UNDELAYED)
    margin = driver.config.joint_limit_margin
    q = Q_MID.copy()
    want = np.zeros(4)
    want[joint] = direction * QD_MAX[joint]
    qd_prev, t, statuses = np.zeros(4), 0.0, []
    stop = Q_MAX[joint] - margin if direction > 0 else Q_MIN[joint] + margin
    for _ in range(int(4.0 / H)):
        driver.set_joint_state(t, q)
        twist = ARM.reduced_camera_jacobian(q) @ want  # the camera twist that would move only this joint
        driver.set_twist(t, six(twist), CAMERA_FRAME, stamp_ns=int(t * 1e9))
        out = driver.step(t)
        check_acceleration(qd_prev, out.qd, H)
        statuses.append(out.status)
        qd_prev = out.qd
        q = q + out.qd * H
        assert np.all(q <= Q_MAX - margin + 1e-9) and np.all(q >= Q_MIN + margin - 1e-9), q
        t += H
    assert abs(q[joint] - stop) < 0.01  # it did get there
    assert DriverStatus.DECELERATING_LIMIT in statuses
    assert statuses[-1] == DriverStatus.HALTED
    assert driver.limit_overrides == 0  # the braking rule alone kept the limit; the clamp never had to


def test_random_commands_keep_every_joint_inside_its_range():
    rng = np.random.default_rng(3)
    for _ in range(15):
        driver = VelocityDriver(UNDELAYED)
        margin = driver.config.joint_limit_margin
        q = rng.uniform(Q_MIN + 0.2, Q_MAX - 0.2)
        qd_prev, t = np.zeros(4), 0.0
        for k in range(300):
            if k % 25 == 0:  # a new random (large) command every 25 steps
                twist = six(rng.normal(0.0, 0.3, 4))
            driver.set_joint_state(t, q)
            driver.set_twist(t, twist, "", stamp_ns=int(t * 1e9))  # '' = the camera frame
            out = driver.step(t)
            check_acceleration(qd_prev, out.qd, H)
            qd_prev = out.qd
            q = q + out.qd * H
            assert np.all(q <= Q_MAX - margin + 1e-9) and np.all(q >= Q_MIN + margin - 1e-9)
            t += H


def test_at_or_past_a_limit_a_joint_may_only_move_back_and_motion_away_is_untouched():
    cfg = UNDELAYED
    q = Q_MID.copy()
    q[2] = Q_MAX[2] + 0.05  # elbow past its upper limit
    up, down = joint_limit_caps(q, cfg, H)
    assert up[2] == 0.0 and down[2] == pytest.approx(QD_MAX[2])

    driver = VelocityDriver(cfg)
    J = ARM.reduced_camera_jacobian(q)
    driver.set_joint_state(0.0, q)
    driver.set_twist(0.0, six(J @ np.array([0.0, 0.0, 0.5, 0.0])), stamp_ns=1)  # into the limit
    out = driver.step(0.0)
    assert out.status == DriverStatus.HALTED and np.allclose(out.qd, 0.0, atol=1e-9)
    assert "elbow" in out.reason

    away = np.array([0.0, 0.0, -0.5, 0.0])
    for k in range(30):
        t = 0.01 * (k + 1)
        driver.set_joint_state(t, q)
        driver.set_twist(t, six(J @ away), stamp_ns=int(t * 1e9))
        out = driver.step(t)
    np.testing.assert_allclose(out.qd, away, atol=1e-9)  # the full requested speed back
    assert out.status == DriverStatus.OK and out.limit_scale == 1.0


def test_limit_scale_reports_the_cap():
    q = Q_MID.copy()
    q[1] = Q_MAX[1] - 0.04  # shoulder 2 cm inside the stop band's outer part
    driver = VelocityDriver(UNDELAYED)
    driver.set_joint_state(0.0, q)
    driver.set_twist(0.0, six(ARM.reduced_camera_jacobian(q) @ np.array([0.0, 2.0, 0.0, 0.0])), stamp_ns=1)
    out = driver.step(0.0)
    up, _ = joint_limit_caps(q, driver.config, H)
    assert 0.0 < up[1] < 2.0
    assert out.status == DriverStatus.DECELERATING_LIMIT
    assert out.limit_scale == pytest.approx(up[1] / 2.0)


# --------------------------------------------------------------------------------------------- singularities
@pytest.mark.parametrize("q3", [0.0, 0.01, np.pi, np.pi - 0.01])  # fully stretched, fully folded
def test_singular_pose_speeds_bounded_and_reported(q3):
    # the pose is outside the real ranges
    wide = DriverConfig(jacobian_lookahead=0.0, q_min=np.full(4, -4.0), q_max=np.full(4, 4.0))
    q = np.array([-0.3, -1.0, q3, 0.1])
    J = ARM.reduced_camera_jacobian(q)
    U, s, _ = np.linalg.svd(J)
    assert s[-1] < 0.01
    rng = np.random.default_rng(1)
    for twist in [0.1 * U[:, -1], *(0.1 * rng.normal(size=(5, 4)))]:
        driver = VelocityDriver(wide)
        for k in range(100):
            driver.set_joint_state(k * H, q)
            driver.set_twist(k * H, six(twist), stamp_ns=int(k * H * 1e9))
            out = driver.step(k * H)
        assert out.status == DriverStatus.DECELERATING_SINGULARITY
        assert out.damping > 0 and out.min_singular_value == pytest.approx(s[-1], abs=1e-9)
        assert np.all(np.abs(out.qd) <= QD_MAX + 1e-12)
        # DLS bound ||qd|| <= ||v|| / (2 mu) (before the velocity scaling, which only shrinks it)
        assert np.linalg.norm(out.qd) <= np.linalg.norm(twist) / (2 * out.damping) + 1e-9


def test_no_damping_away_from_singularities():
    driver = VelocityDriver(UNDELAYED)
    driver.set_joint_state(0.0, Q_MID)
    twist = np.array([0.05, -0.02, 0.01, 0.1])
    for k in range(50):
        driver.set_joint_state(k * H, Q_MID)
        driver.set_twist(k * H, six(twist), stamp_ns=int(k * H * 1e9))
        out = driver.step(k * H)
    assert out.status == DriverStatus.OK and out.damping == 0.0
    np.testing.assert_allclose(ARM.reduced_camera_jacobian(Q_MID) @ out.qd, twist, atol=1e-12)


# --------------------------------------------------------------------------------------------- watchdog
def _moving_driver(q=Q_MID, twist4=(0.25, -0.2, 0.1, 1.0), cfg=UNDELAYED):
    driver = VelocityDriver(cfg)
    t = 0.0
    for _ in range(60):
        driver.set_joint_state(t, q)
        driver.set_twist(t, six(np.array(twist4)), stamp_ns=int(t * 1e9))
        out = driver.step(t)
        t += H
    return driver, out, t - H


def test_watchdog_stops_within_the_deceleration_bound():
    driver, out, t_last = _moving_driver()
    assert out.status == DriverStatus.OK
    qd0 = out.qd
    assert np.max(np.abs(qd0) / QD_MAX) > 0.5  # a fast motion to stop
    bound = float(np.max(np.abs(qd0) / QDD_MAX))
    t, t_stale, t_zero, prev = t_last, None, None, qd0
    while t < t_last + 1.0:
        t += H
        driver.set_joint_state(t, Q_MID)  # joint states keep coming, twists do not
        out = driver.step(t)
        check_acceleration(prev, out.qd, H)
        if np.any(out.qd):  # the tool keeps its direction while braking
            assert np.dot(out.qd, qd0) / (np.linalg.norm(out.qd) * np.linalg.norm(qd0)) > 1 - 1e-9
        prev = out.qd
        if out.status == DriverStatus.STALE and t_stale is None:
            t_stale = t
            assert "twist stale" in out.reason and out.twist_age > driver.config.command_timeout
            assert out.stamp_ns == int(t_last * 1e9)  # still the last twist's stamp
        if t_zero is None and np.all(out.qd == 0.0):
            t_zero = t
    assert t_stale is not None and t_stale <= t_last + driver.config.command_timeout + H + 1e-9
    assert t_zero is not None and t_zero <= t_stale + bound + H + 1e-9


def test_stale_joint_states_stop_the_arm():
    driver, out, t_last = _moving_driver()
    t = t_last
    for _ in range(100):  # twists keep coming, joint states do not
        t += H
        driver.set_twist(t, six(np.array([0.25, -0.2, 0.1, 1.0])), stamp_ns=int(t * 1e9))
        out = driver.step(t)
    assert out.status == DriverStatus.STALE and "joint states stale" in out.reason
    assert np.all(out.qd == 0.0)


def test_no_joint_state_halts():
    driver = VelocityDriver(UNDELAYED)
    driver.set_twist(0.0, six(np.ones(4) * 0.1), stamp_ns=1)
    out = driver.step(0.0)
    assert out.status == DriverStatus.HALTED and np.all(out.qd == 0.0) and math.isnan(out.min_singular_value)


def test_no_twist_yet_is_stale():
    driver = VelocityDriver(UNDELAYED)
    driver.set_joint_state(0.0, Q_MID)
    out = driver.step(0.0)
    assert out.status == DriverStatus.STALE and out.stamp_ns is None and out.twist_age == math.inf


# --------------------------------------------------------------------------------------------- bad twists
@pytest.mark.parametrize(
    "twist, frame, words",
    [
        ([np.nan, 0, 0, 0, 0, 0], CAMERA_FRAME, "non-finite"),
        ([0, 0, np.inf, 0, 0, 0], CAMERA_FRAME, "non-finite"),
        ([0.1, 0, 0, 0, 0, 0], "base_link", "frame 'base_link'"),
        ([0.1, 0, 0, 0], CAMERA_FRAME, "6 values"),
    ],
)
def test_bad_twists_are_rejected_counted_and_the_arm_decays(twist, frame, words):
    driver, out, t = _moving_driver()
    qd0 = out.qd
    with pytest.raises(InvalidInputError, match=words):
        driver.set_twist(t + H, twist, frame, stamp_ns=int((t + H) * 1e9))
    assert driver.rejected_twists == 1
    bound = float(np.max(np.abs(qd0) / QDD_MAX))
    prev, t_zero, k = qd0, None, 0
    while t_zero is None and k < 200:
        k += 1
        driver.set_joint_state(t + k * H, Q_MID)
        out = driver.step(t + k * H)
        check_acceleration(prev, out.qd, H)
        prev = out.qd
        assert out.status == DriverStatus.STALE and "rejected" in out.reason
        assert out.stamp_ns == int((t + H) * 1e9)  # the answer carries the rejected twist's stamp
        if np.all(out.qd == 0.0):
            t_zero = k * H
    assert t_zero is not None and t_zero <= bound + H + 1e-9
    # A good twist afterwards is taken again.
    driver.set_twist(t + (k + 1) * H, six(np.array([0.05, 0.0, 0.0, 0.0])), stamp_ns=int((t + (k + 1) * H) * 1e9))
    assert driver.step(t + (k + 1) * H).status == DriverStatus.OK


def test_angular_components_the_tool_cannot_do_are_flagged():
    driver = VelocityDriver(UNDELAYED)
    driver.set_twist(0.0, [0.0, 0.0, 0.0, 0.2, 0.0, 0.0], stamp_ns=1)
    assert driver.ignored_angular
    driver.set_twist(0.0, [0.0, 0.0, 0.0, 0.0, 0.0, 0.2], stamp_ns=1)
    assert not driver.ignored_angular


# --------------------------------------------------------------------------------------------- accelerations
def test_acceleration_limit_step_to_step_with_jumping_commands_and_jittery_timing():
    """Commands that jump at random, outputs at irregular times (twist answers right after timer ticks included):
    every change is within QDD_MAX * clamp(dt, period, max(2 period, timeout)); watchdog trips included."""
    rng = np.random.default_rng(7)
    driver = VelocityDriver(UNDELAYED)
    q, t, prev, t_prev = Q_MID.copy(), 0.0, np.zeros(4), 0.0
    for k in range(600):
        dt = rng.choice([0.0, 0.001, 0.01, 0.013, 0.03, 0.07])
        t += dt
        driver.set_joint_state(t, q)
        if k % 7 == 0:
            driver.set_twist(t, six(rng.normal(0.0, 0.2, 4)), stamp_ns=int(t * 1e9))
        out = driver.step(t)
        check_acceleration(prev, out.qd, t - t_prev)
        # q stays at Q_MID, far from the limits (integrated trajectories: the joint-limit tests above)
        prev, t_prev = out.qd, t
    assert driver.limit_overrides == 0


def test_rate_limit_keeps_the_direction_of_the_change():
    out = rate_limit(np.zeros(4), np.array([2.0, 1.0, 0.0, -3.0]), QDD_MAX, H)
    assert np.max(np.abs(out) / (QDD_MAX * H)) == pytest.approx(1.0)
    np.testing.assert_allclose(out / np.linalg.norm(out), np.array([2.0, 1.0, 0.0, -3.0]) / np.sqrt(14.0))


def test_invalid_configuration_and_joint_state():
    with pytest.raises(InvalidInputError, match="command_timeout"):
        DriverConfig(command_timeout=0.0)
    with pytest.raises(InvalidInputError, match="limit_braking_fraction"):
        DriverConfig(limit_braking_fraction=1.5)
    driver = VelocityDriver(UNDELAYED)
    with pytest.raises(InvalidInputError, match="4 finite"):
        driver.set_joint_state(0.0, [0.0, np.nan, 1.0, 0.0])
    assert driver.rejected_joint_states == 1


def test_answering_only_the_twists_steps_by_the_time_between_them():
    """Lockstep (the node answers twists only, one per 33 ms frame): each answer may change by QDD_MAX * 33 ms."""
    driver = VelocityDriver(UNDELAYED)
    big = six(ARM.reduced_camera_jacobian(Q_MID) @ np.array([1.5, 0.0, 0.0, 0.0]))
    T, prev, outs = 1 / 30, np.zeros(4), []
    for k in range(10):
        driver.set_joint_state(k * T, Q_MID)
        driver.set_twist(k * T, big, stamp_ns=int(k * T * 1e9))
        out = driver.step(k * T)
        check_acceleration(prev, out.qd, T if k else H)
        outs.append(out.qd)
        prev = out.qd
    assert outs[1][0] - outs[0][0] == pytest.approx(QDD_MAX[0] * T)  # not just one control period's step
    np.testing.assert_allclose(outs[-1], [1.5, 0.0, 0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("lookahead", [0.0, 0.075])
def test_a_straight_line_twist_through_a_delayed_arm(lookahead):
    """The camera held at a constant twist along the row, through an arm that executes each output 0.075 s late
    (the simulator's frame + 10 ms + motor lag): the camera's velocity, by finite differences of the forward
    kinematics, against the twist. The waist turns, so the joint speeds the twist needs keep changing; with the
    Jacobian taken where the joints will be when the command acts the error is a fraction of that with the
    measured joints."""
    delay = 0.075
    driver = VelocityDriver(DriverConfig(jacobian_lookahead=lookahead))
    twist = np.array([0.0, 0.25, 0.0, 0.0])
    q = np.array([0.3, -0.6, 1.4, 1.0])  # over the row, where the spray task tracks (the waist turns ~1 rad/s)
    R0, _ = ARM.camera_pose(q)
    want = R0 @ twist[:3]  # the tool stays level (wz = 0): the camera frame keeps its orientation
    in_flight = [np.zeros(4)] * int(round(delay / H))
    errors, t = [], 0.0
    for k in range(int(0.9 / H)):
        driver.set_joint_state(t, q)
        driver.set_twist(t, six(twist), CAMERA_FRAME)
        out = driver.step(t)
        assert out.status == DriverStatus.OK, out.reason
        in_flight.append(out.qd)
        p_before = ARM.camera_pose(q)[1]
        q = q + in_flight.pop(0) * H
        velocity = (ARM.camera_pose(q)[1] - p_before) / H
        if k * H > 0.4:  # past the start (acceleration limit + delay)
            errors.append(np.linalg.norm(velocity - want))
        t += H
    worst = max(errors)
    if lookahead > 0:
        assert worst < 0.01, worst  # m/s, against 0.25 m/s
    else:
        assert worst > 0.01, worst  # the lag the lookahead removes (if this fails, the test no longer shows it)


# ------------------------------------------------------------------------------------- bad and stale input
def test_an_overflowing_twist_never_poisons_the_driver():
    """|v| ~ 1e307 used to give inf * 0 = NaN in the kinematics, which the rate limiter kept for good."""
    driver, out, t = _moving_driver()
    with pytest.raises(InvalidInputError, match="implausible"):
        driver.set_twist(t + H, [1e307, 0, 0, 0, 0, 0], "", stamp_ns=int((t + H) * 1e9))
    # Even past the plausibility bound, an overflow in the kinematics never reaches the output or the state.
    loose = VelocityDriver(DriverConfig(max_linear_speed=1e308, jacobian_lookahead=0.0, measure_delay=False))
    loose.set_joint_state(0.0, Q_MID)
    loose.set_twist(0.0, six([0.1, 0, 0, 0]), stamp_ns=0)
    first = loose.step(0.0)
    loose.set_twist(H, [1e307, 0, 0, 0, 0, 0], "", stamp_ns=int(H * 1e9))
    bad = loose.step(H)
    assert bad.status == DriverStatus.HALTED and "non-finite" in bad.reason and loose.non_finite_outputs == 1
    for k, drv in enumerate((driver, loose)):
        for j in range(2, 30):
            tj = (t if k == 0 else 0.0) + j * H
            drv.set_joint_state(tj, Q_MID)
            o = drv.step(tj)
            assert np.all(np.isfinite(o.qd)) and np.all(np.isfinite(drv.qd))
        tj += H
        drv.set_joint_state(tj, Q_MID)
        drv.set_twist(tj, six([0.05, 0.0, 0.0, 0.0]), stamp_ns=int(tj * 1e9))
        assert drv.step(tj).status == DriverStatus.OK  # the next valid twist is executed again
    assert np.all(np.isfinite(first.qd))


def test_an_implausible_twist_is_rejected_and_the_arm_decelerates():
    driver, out, t = _moving_driver()
    with pytest.raises(InvalidInputError, match="implausible twist: .v. = 1e\\+06 m/s"):
        driver.set_twist(t + H, [1e6, 0, 0, 0, 0, 0], "", stamp_ns=int((t + H) * 1e9))
    prev = out.qd
    for k in range(1, 100):
        driver.set_joint_state(t + k * H, Q_MID)
        o = driver.step(t + k * H)
        assert o.status == DriverStatus.STALE and "implausible" in o.reason
        assert np.all(np.abs(o.qd) <= np.abs(prev) + 1e-12)  # only ever slower
        prev = o.qd
    assert np.allclose(prev, 0.0)


def test_a_future_stamped_twist_is_rejected_and_its_stamp_never_leaves():
    driver, out, t = _moving_driver()
    with pytest.raises(InvalidInputError, match="in the future"):
        driver.set_twist(t + H, six([0.05, 0, 0, 0]), stamp_ns=int((t + 100.0) * 1e9))
    driver.set_joint_state(t + H, Q_MID)
    o = driver.step(t + H)
    assert o.stamp_ns == out.stamp_ns == int(t * 1e9) and o.status == DriverStatus.STALE
    with pytest.raises(InvalidInputError, match="in the future"):
        driver.set_joint_state(t + 2 * H, Q_MID, stamp=t + 1.0)
    assert driver.rejected_joint_states == 1


def test_a_late_twist_is_not_executed_and_late_is_told_from_lost():
    driver, out, t = _moving_driver()
    t += H
    driver.set_joint_state(t, Q_MID)
    with pytest.raises(StaleInputError, match="late"):  # answers a frame 100 ms old
        driver.set_twist(t, six([-0.5, 0.4, 0.0, 0.0]), stamp_ns=int((t - 0.1) * 1e9))
    o = driver.step(t)  # dropped: the fresh twist held (10 ms old) goes on, its stamp on the output
    assert o.status == DriverStatus.OK and driver.late_twists == 1 and driver.accepted_twists == 60
    np.testing.assert_allclose(o.qd, out.qd, atol=1e-9)
    assert o.stamp_ns == out.stamp_ns
    for k in range(1, 8):  # only late twists from now on: once the held one's frame is too old, LATE
        tk = t + k * 0.01
        driver.set_joint_state(tk, Q_MID)
        with pytest.raises(StaleInputError):
            driver.set_twist(tk, six([-0.5, 0.4, 0.0, 0.0]), stamp_ns=int((tk - 0.1) * 1e9))
        o = driver.step(tk)
    assert o.status == DriverStatus.LATE and driver.late_twists == 8
    assert np.all(np.abs(o.qd) <= np.abs(out.qd) + 1e-12)
    t = tk
    # an accepted twist that ages past the bound before the next one comes is not executed any more either
    driver.set_twist(t, six([0.25, -0.2, 0.1, 1.0]), stamp_ns=int((t - 0.05) * 1e9))
    assert driver.step(t).status in (DriverStatus.OK, DriverStatus.DECELERATING_LIMIT)
    driver.set_joint_state(t + 0.02, Q_MID)  # 70 ms: past the bound
    assert driver.step(t + 0.02).status == DriverStatus.LATE
    # then nothing at all comes: lost, not late
    for k in range(2, 10):
        driver.set_joint_state(t + k * 0.01, Q_MID)
        o = driver.step(t + k * 0.01)
    assert o.status == DriverStatus.STALE and "none for" in o.reason


def test_near_the_age_bound_a_held_twist_only_brakes():
    """A twist whose frame is within the transport allowance of max_twist_age gives a command that may leave
    after the bound: no joint faster than in the last output, none reversed."""
    driver, out, t = _moving_driver(twist4=(0.05, -0.04, 0.02, 0.2))
    cfg = driver.config
    assert cfg.transport_allowance == 0.010
    t += H
    age = cfg.max_twist_age - cfg.transport_allowance + 0.002  # just inside the zone
    driver.set_joint_state(t, Q_MID)
    driver.set_twist(t, six([0.4, 0.3, -0.2, -1.5]), stamp_ns=int((t - age) * 1e9))  # faster, other way
    o = driver.step(t)
    assert o.status == DriverStatus.OK and driver.braking_holds == 1
    assert np.all(np.abs(o.qd) <= np.abs(out.qd) + 1e-12) and np.all(o.qd * out.qd >= 0.0), (o.qd, out.qd)
    # the same twist a little fresher (outside the zone) is followed
    driver, out, t = _moving_driver(twist4=(0.05, -0.04, 0.02, 0.2))
    t += H
    driver.set_joint_state(t, Q_MID)
    driver.set_twist(t, six([0.4, 0.3, -0.2, -1.5]), stamp_ns=int((t - age + 0.004) * 1e9))
    o = driver.step(t)
    assert driver.braking_holds == 0 and np.any(np.abs(o.qd) > np.abs(out.qd) + 1e-6)


def test_an_output_whose_send_was_held_up_past_the_zone_only_brakes():
    """The step ran with a fresh frame; the send comes 20 ms later, within the allowance of the bound: the output
    sent may not be faster than the one before it (at_sending), and an on-time send is untouched."""
    driver, out, t = _moving_driver(twist4=(0.05, -0.04, 0.02, 0.2))
    cfg = driver.config
    t += H
    driver.set_joint_state(t, Q_MID)
    driver.set_twist(t, six([0.4, 0.3, -0.2, -1.5]), stamp_ns=int((t - 0.030) * 1e9))  # fresh: followed
    o = driver.step(t)
    assert np.any(np.abs(o.qd) > np.abs(out.qd) + 1e-6)
    np.testing.assert_allclose(driver.at_sending(t + 0.001), o.qd)  # sent at once: as computed
    late = t + cfg.max_twist_age - 0.030 - cfg.transport_allowance + 0.002  # held up 20+ ms
    sent = driver.at_sending(late)
    assert np.all(np.abs(sent) <= np.abs(out.qd) + 1e-12) and np.all(sent * out.qd >= 0.0), (sent, out.qd)
    np.testing.assert_allclose(driver.qd, sent)  # what was sent is the output the next step goes on from


def test_no_faster_keeps_direction_and_caps_speed():
    np.testing.assert_allclose(
        no_faster(np.array([0.5, -0.2, 0.3, -0.1]), np.array([0.3, -0.4, -0.1, 0.0])), [0.3, -0.2, 0.0, 0.0]
    )


def test_joint_states_are_dated_by_their_stamp():
    driver, out, t = _moving_driver()
    t += H
    driver.set_twist(t, six([0.25, -0.2, 0.1, 1.0]), stamp_ns=int(t * 1e9))
    driver.set_joint_state(t, Q_MID, stamp=t - 0.2)  # arrives now, measured 0.2 s ago: older than held
    assert driver.step(t).status != DriverStatus.STALE  # the newer measurement held stands
    driver.set_joint_state(t + 0.1, Q_MID, stamp=t + 0.1 - 0.08)  # measured 80 ms before it arrived
    driver.set_twist(t + 0.1, six([0.25, -0.2, 0.1, 1.0]), stamp_ns=int((t + 0.1) * 1e9))
    o = driver.step(t + 0.1)
    assert o.status == DriverStatus.STALE and "joint states stale" in o.reason
    assert o.joint_state_age == pytest.approx(0.08)


# ------------------------------------------------------------------ against the simulated arm (ground truth)
def _arm_loop(driver, arm, seconds, twist_of, delay_ns, stall=None, js_every_ns=8_000_000, period_ns=10_000_000):
    """The driver at `period_ns` against spray_sim's arm (motor lag, limits, its own 50 ms watchdog) with a
    transport delay: joint states every 8 ms (stamped when measured), each command acting delay_ns after it was
    sent. stall=(t0, t1): the driver sends nothing in [t0, t1) s (a SIGSTOP)."""
    next_js, next_cmd = 0, 0
    while arm.t_ns < seconds * 1e9:
        t = arm.t_ns * 1e-9
        if arm.t_ns >= next_js:
            q, qd = arm.measured()
            driver.set_joint_state(t, q, stamp=t, qd=qd)
            next_js += js_every_ns
        if arm.t_ns >= next_cmd:
            next_cmd += period_ns
            if stall is None or not stall[0] <= t < stall[1]:
                twist = twist_of(t, arm.q)
                if twist is not None:
                    driver.set_twist(t, twist, stamp_ns=arm.t_ns)
                arm.push_command(arm.t_ns + delay_ns, driver.step(t).qd)
        arm.advance_to(arm.t_ns + 1_000_000, 1_000_000)


def test_the_command_to_effect_delay_is_measured_and_used():
    from spray_sim.arm_dynamics import ArmDynamics, ArmDynamicsConfig

    rng = np.random.default_rng(5)
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0))
    driver = VelocityDriver(DriverConfig(jacobian_lookahead=0.075, actuation_delay=0.075))
    state = {"v": np.zeros(4), "next": 0.0}

    def wander(t, q):  # a new random camera velocity every 0.1 s, back towards the middle of the ranges
        if t >= state["next"]:
            state["v"] = rng.normal(0.0, 0.08, 4) * np.array([1, 1, 1, 3])
            state["next"] = t + 0.1
        return six(ARM.reduced_camera_jacobian(q) @ (0.5 * (Q_MID - q)) + state["v"])

    _arm_loop(driver, arm, 6.0, wander, delay_ns=20_000_000)
    typical, conservative = driver.effect_delay()
    assert driver.delay.measured
    assert typical == pytest.approx(0.020 + 0.030, abs=0.01) and conservative >= typical  # transport + 30 ms lag
    assert driver.step(arm.t_ns * 1e-9).effect_delay == pytest.approx(typical)


@pytest.mark.parametrize("stall_at", [0.6, 0.9, 1.2, 1.5])
def test_a_stalled_driver_never_drives_a_joint_onto_its_hard_stop(stall_at):
    """A planner that drives the elbow towards its upper limit at full speed; the driver stalls for 300 ms at some
    point of the approach. The arm holds the last command for its watchdog's 50 ms, then brakes by itself: the
    simulated arm's hard stop is never touched (its own count of hits)."""
    from spray_sim.arm_dynamics import ArmDynamics, ArmDynamicsConfig

    q0 = Q_MID.copy()
    q0[2] = 1.0
    arm = ArmDynamics(q0, ArmDynamicsConfig(encoder_noise=0.0))
    driver = VelocityDriver(DriverConfig())
    push = np.array([0.0, 0.0, QD_MAX[2], 0.0])
    _arm_loop(
        driver,
        arm,
        2.5,
        lambda t, q: six(ARM.reduced_camera_jacobian(q) @ push),
        delay_ns=2_000_000,
        stall=(stall_at, stall_at + 0.3),
    )
    assert arm.limit_hits == 0 and arm.q[2] < Q_MAX[2], (arm.q, arm.limit_hits)
    assert arm.q[2] > Q_MAX[2] - 0.15  # it did go most of the way
