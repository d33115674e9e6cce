"""spray_sim.arm_dynamics: limits, hard stops, motor lag, latency queue, watchdog, encoder noise."""

import numpy as np
import pytest

from spray_core.arm_model import Q_MAX, Q_MIN, QD_MAX, QDD_MAX
from spray_core.errors import InvalidInputError
from spray_sim.arm_dynamics import ArmDynamics, ArmDynamicsConfig, CommandQueue

MS = 1_000_000
Q_MID = (Q_MIN + Q_MAX) / 2


def run(arm, until_ns, record=False):
    qs, qds = [], []
    while arm.t_ns < until_ns:
        arm.step(MS)
        if record:
            qs.append(arm.q.copy())
            qds.append(arm.qd.copy())
    return np.array(qs), np.array(qds)


def test_velocity_and_acceleration_limits():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(motor_time_constant=0.0, command_timeout=10.0, encoder_noise=0.0))
    arm.push_command(0, [100.0, -100.0, 100.0, -100.0])
    q, qd = run(arm, 300 * MS, record=True)
    acc = np.diff(qd, axis=0) / 1e-3
    assert np.all(np.abs(qd) <= QD_MAX + 1e-12)
    assert np.all(np.abs(acc) <= QDD_MAX + 1e-9)
    # it does reach the velocity limit (waist: 2 rad/s at 6 rad/s^2 -> 0.33 s) on the fast joints
    assert abs(qd[-1, 3]) == pytest.approx(QD_MAX[3]) or np.any(np.isclose(np.abs(qd[:, 3]), QD_MAX[3]))


def test_hard_stops_clamp_position_and_zero_velocity():
    arm = ArmDynamics(Q_MAX - 0.01, ArmDynamicsConfig(motor_time_constant=0.0, command_timeout=10.0, encoder_noise=0.0))
    arm.push_command(0, [1.0, 1.0, 1.0, 1.0])
    q, qd = run(arm, 500 * MS, record=True)
    assert np.all(q <= Q_MAX + 1e-12)
    assert np.allclose(q[-1], Q_MAX)
    assert np.allclose(qd[-1], 0.0)
    assert arm.limit_hits > 0
    # moving away from the stop works
    arm.push_command(arm.t_ns, [-0.5, -0.5, -0.5, -0.5])
    run(arm, arm.t_ns + 300 * MS)
    assert np.all(arm.q < Q_MAX - 0.05)


def test_motor_lag_step_response_time_constant():
    tau = 0.03
    arm = ArmDynamics(
        Q_MID, ArmDynamicsConfig(motor_time_constant=tau, command_timeout=10.0, encoder_noise=0.0, qdd_max=(1e6,) * 4)
    )
    u = 0.2
    arm.push_command(0, [u, 0.0, 0.0, 0.0])
    _, qd = run(arm, 200 * MS, record=True)
    t = (np.arange(len(qd)) + 1) * 1e-3
    assert np.allclose(qd[:, 0], u * (1 - np.exp(-t / tau)), atol=1e-9)
    # 63.2 % of the step at t = tau
    assert qd[29, 0] / u == pytest.approx(1 - np.exp(-1), abs=1e-9)


def test_queue_applies_commands_at_their_effective_time_in_order():
    q = CommandQueue()
    q.push(50, [2, 0, 0, 0])
    q.push(10, [1, 0, 0, 0])
    q.push(50, [3, 0, 0, 0])
    assert q.pop_due(9) == []
    due = q.pop_due(50)
    assert [t for t, _, _, _ in due] == [10, 50, 50]
    assert [v[0] for _, v, _, _ in due] == [1, 2, 3]  # ties keep arrival order
    with pytest.raises(InvalidInputError):
        q.push(0, [np.nan, 0, 0, 0])
    with pytest.raises(InvalidInputError):
        q.push(0, [0, 0, 0])


def test_command_takes_effect_at_its_time_then_the_watchdog_stops_the_arm():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(motor_time_constant=0.0, command_timeout=0.1, encoder_noise=0.0))
    arm.push_command(43 * MS, [0.5, 0, 0, 0])
    run(arm, 43 * MS)
    assert arm.qd[0] == 0.0
    run(arm, 44 * MS)
    assert arm.qd[0] > 0.0
    run(arm, 143 * MS)
    assert arm.qd[0] == pytest.approx(0.5)
    run(arm, 400 * MS)
    assert arm.qd[0] == 0.0  # stopped: no command for more than 0.1 s
    assert arm.timeouts >= 1


def test_encoder_noise_on_published_positions_only():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.001), rng=np.random.default_rng(1))
    samples = np.array([arm.measured()[0] for _ in range(4000)])
    assert np.allclose(samples.mean(axis=0), Q_MID, atol=1e-4)
    assert np.allclose(samples.std(axis=0), 0.001, rtol=0.1)
    assert np.allclose(arm.q, Q_MID)


def test_advance_splits_steps_at_command_times():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(motor_time_constant=0.0, command_timeout=1.0, encoder_noise=0.0))
    arm.push_command(3_300_000, [0.1, 0, 0, 0])  # due in the middle of a 2 ms step
    arm.advance_to(6 * MS, max_step_ns=2 * MS)
    # acceleration-limited from 3.3 ms: 2.7 ms at 6 rad/s^2
    assert arm.qd[0] == pytest.approx(QDD_MAX[0] * 0.0027, rel=1e-9)


def test_the_watchdog_stops_the_arm_50_ms_after_the_last_command_and_logs_it():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0))
    assert arm.config.command_timeout == pytest.approx(0.05)
    arm.push_command(0, [0.5, 0.0, 0.0, 0.0])
    run(arm, 40 * MS)
    moving = arm.qd[0]
    run(arm, 49 * MS)
    assert arm.qd[0] >= moving - 1e-9  # still following the command at 49 ms
    run(arm, 400 * MS)
    kinds = [k for k, _ in arm.events]
    assert kinds == ["watchdog", "rest"]
    t_watchdog = dict(arm.events)["watchdog"]
    assert 50 * MS < t_watchdog <= 51 * MS
    assert np.allclose(arm.qd, 0.0, atol=1e-3)


def test_halt_drops_queued_commands_and_stops_at_once():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(motor_time_constant=0.0, encoder_noise=0.0))
    arm.push_command(0, [1.0, 0.0, 0.0, 0.0])
    arm.push_command(30 * MS, [2.0, 0.0, 0.0, 0.0])  # queued, must never act
    run(arm, 20 * MS)
    arm.halt(20 * MS)
    _, qd = run(arm, 300 * MS, record=True)
    assert np.all(qd[:, 0] <= qd[0, 0] + 1e-12)  # only slows down after the halt
    assert abs(arm.qd[0]) < 1e-3 and arm.halts == 1 and ("halt", 20 * MS) in arm.events


def test_commands_acting_on_stale_frames_are_counted_unless_they_brake():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0, command_timeout=1.0, refuse_stale_commands=False))
    arm.stale_after_ns = 67 * MS
    arm.push_command(10 * MS, [0.5, 0.0, 0.0, 0.0], stamp_ns=0)  # 10 ms after its frame: fresh
    arm.push_command(100 * MS, [0.8, 0.0, 0.0, 0.0], stamp_ns=20 * MS)  # 80 ms after: stale, speeds up
    arm.push_command(200 * MS, [0.4, 0.0, 0.0, 0.0], stamp_ns=20 * MS)  # stale stamp, but only brakes
    arm.push_command(300 * MS, [-0.4, 0.0, 0.0, 0.0], stamp_ns=20 * MS)  # reverses: stale control
    arm.push_command(400 * MS, [-0.2, 0.0, 0.0, 0.0], stamp_ns=None)  # answers no frame
    run(arm, 500 * MS)
    assert arm.stale_commands == 2


def test_a_command_below_the_coasting_speed_after_a_watchdog_stop_brakes():
    """After the watchdog zeroed the command, the joint still coasts: an old-stamped command slower than that
    motion (and than the last command received) slows it down (braking), one faster than both speeds it up
    again (stale)."""
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0, command_timeout=0.05, refuse_stale_commands=False))
    arm.stale_after_ns = 67 * MS
    for t in range(0, 320, 20):  # fresh commands every 20 ms: at 0.8 rad/s by 300 ms
        arm.push_command(t * MS, [0.8, 0.0, 0.0, 0.0], stamp_ns=max(t - 20, 0) * MS)
    run(arm, 360 * MS)  # the watchdog stopped the command at 350 ms; the joint coasts down
    assert arm.timeouts == 1 and not np.any(arm.command) and 0.3 < arm.qd[0] < 0.8
    coasting = float(arm.qd[0])
    arm.push_command(arm.t_ns, [0.5 * coasting, 0.0, 0.0, 0.0], stamp_ns=280 * MS)  # 80 ms old, slower
    run(arm, 362 * MS)
    assert arm.stale_commands == 0
    arm.push_command(arm.t_ns, [0.9, 0.0, 0.0, 0.0], stamp_ns=280 * MS)  # faster than both: stale
    run(arm, 364 * MS)
    assert arm.stale_commands == 1


def test_a_realtime_command_is_judged_by_when_it_was_sent():
    """Sent 50 ms after its frame, it reached the arm 30 ms later (the receiver's delay): not stale, but it acts
    when it arrives; sent 70 ms after its frame it is stale however fast it arrives."""
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0, command_timeout=1.0, refuse_stale_commands=False))
    arm.stale_after_ns = 67 * MS
    arm.push_command(80 * MS, [0.5, 0.0, 0.0, 0.0], stamp_ns=0, sent_ns=50 * MS)
    run(arm, 79 * MS)
    assert not np.any(arm.command)  # not before its arrival
    run(arm, 100 * MS)
    assert arm.command[0] == 0.5 and arm.stale_commands == 0
    arm.push_command(101 * MS, [0.8, 0.0, 0.0, 0.0], stamp_ns=30 * MS, sent_ns=100 * MS)
    run(arm, 110 * MS)
    assert arm.stale_commands == 1 and abs(arm.stale_ages[0] - 0.070) < 1e-9


def test_the_controller_refuses_a_stale_command_and_brakes_instead():
    """The default: a command sent 80 ms after its frame that would speed the joint up is refused (counted, never
    in effect: the joint slows down from there); a stale-stamped command that only brakes still acts, and so
    does the next fresh one."""
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0, command_timeout=1.0))
    arm.stale_after_ns = 67 * MS
    arm.push_command(0, [0.5, 0.0, 0.0, 0.0], stamp_ns=0, sent_ns=10 * MS)
    run(arm, 200 * MS)
    moving = float(arm.qd[0])
    assert moving > 0.45
    arm.push_command(200 * MS, [1.0, 0.0, 0.0, 0.0], stamp_ns=120 * MS, sent_ns=200 * MS)  # 80 ms: stale
    _, qd = run(arm, 300 * MS, record=True)
    assert arm.stale_refused == 1 and arm.stale_commands == 0
    assert not np.any(arm.command) and np.all(np.diff(qd[:, 0]) <= 1e-12) and arm.qd[0] < moving
    arm.push_command(300 * MS, [0.0, 0.0, 0.0, 0.0], stamp_ns=200 * MS, sent_ns=300 * MS)  # stale, brakes: acts
    arm.push_command(310 * MS, [0.3, 0.0, 0.0, 0.0], stamp_ns=290 * MS, sent_ns=310 * MS)  # fresh
    run(arm, 320 * MS)
    assert arm.command[0] == 0.3 and arm.stale_refused == 1 and arm.stale_commands == 0
    assert abs(arm.stale_ages[0] - 0.080) < 1e-9


def test_braking_time_is_the_time_to_rest_under_a_zero_command():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0, command_timeout=10.0))
    t = arm.braking_time(np.array([2.0, 0.0, 0.0, 0.0]))
    assert 2.0 / QDD_MAX[0] < t < 2.0 / QDD_MAX[0] + 0.2  # the deceleration limit, then the motor lag's tail
    arm.push_command(0, [2.0, 0.0, 0.0, 0.0])
    run(arm, 450 * MS)  # at full speed, short of the stop
    assert arm.qd[0] == pytest.approx(2.0, abs=0.01)
    qd0 = arm.qd.copy()
    arm.push_command(arm.t_ns, [0.0, 0.0, 0.0, 0.0])
    t0 = arm.t_ns
    while abs(arm.qd[0]) >= 0.01:
        arm.step(MS)
    assert (arm.t_ns - t0) * 1e-9 == pytest.approx(arm.braking_time(qd0), abs=0.002)


def test_the_predicted_state_is_the_one_the_arm_then_reaches_and_leaves_it_untouched():
    arm = ArmDynamics(Q_MID, ArmDynamicsConfig(encoder_noise=0.0))
    arm.push_command(5 * MS, [0.5, -0.3, 0.2, 1.0])
    arm.push_command(12 * MS, [0.1, 0.0, -0.2, 0.0])
    run(arm, 3 * MS)
    q_then, qd_then = arm.predicted(20 * MS)
    assert arm.t_ns == 3 * MS and len(arm.queue) == 2  # untouched
    run(arm, 20 * MS)
    np.testing.assert_allclose(arm.q, q_then, atol=1e-12)
    np.testing.assert_allclose(arm.qd, qd_then, atol=1e-12)
