"""spray_core.delay.DelayEstimator against the simulated arm (spray_sim.arm_dynamics) as the ground truth: a known
transport delay, with and without the motor lag; no information, no estimate; a restart of time."""

import numpy as np
import pytest

from spray_core.arm_model import Q_MAX, Q_MIN
from spray_core.delay import DelayEstimator
from spray_sim.arm_dynamics import ArmDynamics, ArmDynamicsConfig

MS = 1_000_000


def drive(delay_ms: float, period_ms: float, tau: float, seconds: float = 6.0, qdd=None, constant=False, seed=0):
    """Random-walk joint velocity commands every period_ms acting delay_ms later on the arm; the estimator sees
    the commands at their send time and the arm's velocities at 125 Hz."""
    rng = np.random.default_rng(seed)
    cfg = ArmDynamicsConfig(
        motor_time_constant=tau,
        encoder_noise=0.0,
        command_timeout=10.0,
        **({} if qdd is None else {"qdd_max": (qdd,) * 4}),
    )
    arm = ArmDynamics((Q_MIN + Q_MAX) / 2, cfg)
    est = DelayEstimator(prior=0.075)
    next_cmd_ns, cmd = 0, np.full(4, 0.2)
    while arm.t_ns < seconds * 1e9:
        if arm.t_ns >= next_cmd_ns:
            if not constant:
                cmd = np.clip(cmd + rng.normal(0, 0.08, 4), -0.5, 0.5) * 0.97
            arm.push_command(arm.t_ns + int(delay_ms * MS), cmd)
            est.command(arm.t_ns * 1e-9, cmd)
            next_cmd_ns += int(period_ms * MS)
        arm.advance_to(arm.t_ns + 8 * MS, 1 * MS)
        est.measure(arm.t_ns * 1e-9, arm.qd)
    return est


@pytest.mark.parametrize("delay_ms", [5.0, 43.0, 120.0])
def test_a_pure_transport_delay_is_found_to_the_grid(delay_ms):
    est = drive(delay_ms, 33.3, tau=0.0, qdd=1e6)  # no lag, no acceleration limit: the response is the command
    assert est.measured and est.fits >= 4
    assert est.value == pytest.approx(delay_ms * 1e-3, abs=0.003)
    assert est.upper >= est.value


def test_with_the_motor_lag_the_delay_is_the_transport_plus_the_lag():
    """The mean delay of the fitted first-order-plus-dead-time model: d + tau (the arm's acceleration limit adds a
    little); the lockstep latency model (a frame + 10 ms) and realtime (on arrival) told apart."""
    tau = 0.03
    est = drive(43.0, 33.3, tau=tau)
    assert est.value == pytest.approx(0.043 + tau, abs=0.008) and est.lag == pytest.approx(tau, abs=0.011)
    fast = drive(1.0, 10.0, tau=tau)  # realtime: commands act on arrival
    assert fast.value == pytest.approx(0.001 + tau, abs=0.008) and fast.value < est.value - 0.03


def test_without_excitation_the_prior_stands():
    est = drive(43.0, 33.3, tau=0.03, constant=True)
    assert not est.measured and est.value == est.upper == pytest.approx(0.075) and est.skipped > 0


def test_time_going_back_starts_over():
    est = drive(43.0, 33.3, tau=0.0, qdd=1e6)
    est.command(0.0, np.zeros(4))  # a replay restarted
    est.measure(0.001, np.zeros(4))
    assert est.value == pytest.approx(0.043, abs=0.003)  # the fits made so far still stand
    assert len(est._commands) == 1 and len(est._measured) == 1


def test_non_finite_input_is_ignored():
    est = DelayEstimator(prior=0.05)
    est.command(0.0, [np.nan, 0.0])
    est.measure(0.0, [np.inf, 0.0])
    assert not est._commands and not est._measured
    with pytest.raises(ValueError):
        DelayEstimator(prior=0.5, max_delay=0.25)


def test_a_plant_that_does_not_follow_gives_no_estimate():
    """Commands that change, a response that stays still (a harness, an unpowered arm): no delay is inferred."""
    est = DelayEstimator(prior=0.0)
    rng = np.random.default_rng(1)
    for k in range(600):
        t = k * 0.01
        if k % 3 == 0:
            est.command(t, rng.normal(0, 0.3, 4))
        est.measure(t, np.zeros(4))
    assert not est.measured and est.value == 0.0
