"""IBVS (eq. 16-17) with the feed-forward, and the baseline [6], on an exact linear model of the features."""

import math

import numpy as np
import pytest

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_planner.ibvs import baseline_velocity, depth_from_size, ibvs_velocity
from spray_planner.potential_field import predict_features, reduced_interaction

CAM = PinholeCamera.from_focal_length(1000, 1000, 0.010, 10e-6)
S_STAR = np.array([493.0, 582.0, 262.0])
Z_STAR = 0.49


def _servo(controller, v_target, cycles=120, period=1 / 30):
    """Closed loop on the exact parallel-target model: the camera and the crop move, the features follow."""
    s, depth = np.array([620.0, 450.0, 220.0]), Z_STAR * 262.0 / 220.0
    for _ in range(cycles):
        v = controller(s, depth_from_size(s[2], S_STAR[2], Z_STAR))
        relative = (np.asarray(v)[:3] - v_target) * period  # camera displacement relative to the crop
        s = predict_features(CAM, s, depth, relative)
        depth -= relative[2]
    return s


def test_ibvs_without_motion_is_the_baseline():
    s = np.array([600.0, 500.0, 240.0])
    v1 = ibvs_velocity(CAM, s, S_STAR, 0.5, 5.0, np.zeros(3))
    v2 = baseline_velocity(CAM, s, S_STAR, 0.5, 5.0)
    np.testing.assert_allclose(v1, v2)
    # The direction is right: the command reduces the error to first order.
    L = reduced_interaction(CAM, s, 0.5)
    assert np.dot(L @ v2, s - S_STAR) < 0


def test_feed_forward_tracks_a_moving_crop_and_the_baseline_lags():
    v_t = np.array([0.1, -0.2, 0.0])  # the crop's velocity in the camera frame
    gain = 6.0
    s_ff = _servo(lambda s, z: ibvs_velocity(CAM, s, S_STAR, z, gain, v_t), v_t)
    np.testing.assert_allclose(s_ff, S_STAR, atol=0.05)
    s_bl = _servo(lambda s, z: baseline_velocity(CAM, s, S_STAR, z, gain), v_t)
    # Continuous-time analysis: the baseline settles where L (v_c − v_t) = 0 with v_c = −λ L⁺ e, i.e. e = −L v_t/λ.
    expected = -reduced_interaction(CAM, S_STAR, Z_STAR) @ v_t / gain
    np.testing.assert_allclose(s_bl - S_STAR, expected, rtol=0.15, atol=1.0)
    assert np.linalg.norm(s_bl - S_STAR) > 20.0


def test_waypoint_rate_is_fed_forward():
    s = S_STAR.copy()
    rate = np.array([30.0, 0.0, 0.0])  # the plan moves the centroid at 30 px/s
    v = ibvs_velocity(CAM, s, S_STAR, Z_STAR, 5.0, np.zeros(3), rate)
    L = reduced_interaction(CAM, s, Z_STAR)
    np.testing.assert_allclose(L @ v, rate, atol=1e-9)


def test_four_dof_servo_turns_the_wrist_for_the_orientation_feature():
    s = np.array([500.0, 500.0, 262.0, 0.3])
    s_star = np.array([500.0, 500.0, 262.0, 0.0])
    v = baseline_velocity(CAM, s, s_star, Z_STAR, 5.0, dof=4)
    assert v[3] > 0  # the orientation feature decreases with +ωz
    np.testing.assert_allclose(v[:3], 0.0, atol=1e-9)
    # Orientation is defined modulo π: an error of π − 0.1 is really −0.1.
    v_wrap = baseline_velocity(
        CAM,
        np.array([500.0, 500.0, 262.0, np.pi / 2 - 0.05]),
        np.array([500.0, 500.0, 262.0, -np.pi / 2 + 0.05]),
        Z_STAR,
        5.0,
        dof=4,
    )
    assert v_wrap[3] == pytest.approx(-5.0 * 0.1)


def test_bad_input_raises():
    with pytest.raises(InvalidInputError, match="non-finite"):
        ibvs_velocity(CAM, np.array([np.nan, 0, 1.0]), S_STAR, 0.5, 1.0, np.zeros(3))
    with pytest.raises(InvalidInputError):
        baseline_velocity(CAM, S_STAR, S_STAR, -0.1, 1.0)
    with pytest.raises(InvalidInputError):
        depth_from_size(0.0, 262.0, 0.49)
    with pytest.raises(InvalidInputError):
        baseline_velocity(CAM, np.ones(4), np.ones(4), 0.5, 1.0, dof=3)


def test_adaptive_gain_is_visps_law():
    from spray_planner.ibvs import adaptive_gain

    l0, linf, slope = 4.0, 0.4, 30.0
    assert adaptive_gain(0.0, l0, linf, slope) == pytest.approx(l0)
    assert adaptive_gain(1e3, l0, linf, slope) == pytest.approx(linf)
    h = 1e-7  # the slope at zero is −λ'0 by construction
    assert (adaptive_gain(h, l0, linf, slope) - l0) / h == pytest.approx(-slope, rel=1e-5)
    x = 0.05
    assert adaptive_gain(x, l0, linf, slope) == pytest.approx(3.6 * math.exp(-30 * 0.05 / 3.6) + 0.4)
    with pytest.raises(InvalidInputError):
        adaptive_gain(0.1, 0.4, 4.0, slope)
