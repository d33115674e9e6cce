"""The servo's methods (spray_core.methods): the ablation variants against the laws they are made of."""

import numpy as np
import pytest

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.methods import ABLATION, METHODS, MPC_SERVO
from spray_planner.ibvs import adaptive_gain, baseline_velocity, ibvs_velocity
from spray_planner.potential_field import PotentialFieldParams
from spray_planner.servo import ADAPTIVE_INFINITY_RATIO, ADAPTIVE_SLOPE_RATIO, VisualServo

CAM = PinholeCamera(566.0, 566.0, 319.5, 239.5, 640, 480)
S_STAR = np.array([319.5, 239.5, 202.0])
V_T = np.array([0.0, -0.25, 0.0])  # the crop's velocity in the camera frame


def servo(method, gain=8.0):
    return VisualServo(CAM, method, gain, PotentialFieldParams(dof=3))


def test_every_method_is_known_to_the_servo_and_the_ablation_lists_all_but_the_mpc_peer():
    # the ablation takes the paper's method apart; the MPC servo is a peer compared in the benchmark (issue 19)
    assert set(METHODS) - set(ABLATION) == {MPC_SERVO} and len(ABLATION) == 6
    for m in METHODS:
        servo(m)
    with pytest.raises(InvalidInputError):
        servo("pid")


def test_the_baseline_has_no_feed_forward_and_baseline_ff_adds_exactly_it():
    s = np.array([300.0, 250.0, 190.0])
    a = servo("baseline").command(0.0, s, S_STAR, 0.12, V_T, np.zeros(3)).twist
    b = servo("baseline_ff").command(0.0, s, S_STAR, 0.12, V_T, np.zeros(3)).twist
    np.testing.assert_allclose(a, baseline_velocity(CAM, s, S_STAR, 0.12, 8.0))
    np.testing.assert_allclose(b - a, V_T, atol=1e-12)
    at_goal = servo("baseline_ff").command(0.0, S_STAR, S_STAR, 0.12, V_T, np.zeros(3))
    np.testing.assert_allclose(at_goal.twist, V_T, atol=1e-12)  # on the goal it moves with the crop
    assert at_goal.plan is None and at_goal.waypoint is S_STAR


@pytest.mark.parametrize("offset_px", [0.0, 5.0, 40.0, 200.0])
def test_adaptive_ibvs_is_ibvs_with_visps_gain_of_the_normalized_error(offset_px):
    s = S_STAR + np.array([offset_px, -0.5 * offset_px, 0.0])
    out = servo("adaptive_ibvs").command(0.0, s, S_STAR, 0.12, V_T, np.zeros(3)).twist
    lam = adaptive_gain(offset_px / CAM.fx, 8.0, ADAPTIVE_INFINITY_RATIO * 8.0, ADAPTIVE_SLOPE_RATIO * 8.0)
    np.testing.assert_allclose(out, ibvs_velocity(CAM, s, S_STAR, 0.12, lam, V_T))
    if offset_px == 0.0:
        assert lam == pytest.approx(8.0)
    if offset_px >= 200.0:
        assert lam < 0.4 * 8.0  # far from the goal the gain has come down towards λ∞


def test_the_field_variants_keep_only_their_terms_and_never_switch_a_term_on():
    terms = {
        m: (servo(m).params.use_fov, servo(m).params.use_joint_limits)
        for m in ("potential_field", "pf_fov", "pf_attraction")
    }
    assert terms == {"potential_field": (True, True), "pf_fov": (True, False), "pf_attraction": (False, False)}
    off = VisualServo(CAM, "potential_field", 8.0, PotentialFieldParams(dof=3, use_fov=False))
    assert not off.params.use_fov  # the paper's scenarios switch terms off; the method does not switch them on
    s = np.array([600.0, 250.0, 190.0])  # near the image border: the field-of-view term acts
    with_fov = servo("pf_fov").command(0.0, s, S_STAR, 0.12, np.zeros(3), np.zeros(3))
    without = servo("pf_attraction").command(0.0, s, S_STAR, 0.12, np.zeros(3), np.zeros(3))
    assert with_fov.plan is not None and without.plan is not None
    assert not np.allclose(with_fov.plan.waypoint(3), without.plan.waypoint(3))
