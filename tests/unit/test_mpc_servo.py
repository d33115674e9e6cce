"""The constrained MPC servo (spray_planner.mpc_servo) against closed forms, the exact camera model and its limits."""

import numpy as np
import pytest

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_planner.ibvs import ibvs_velocity
from spray_planner.mpc_servo import JointLimits, Lead, MpcParams, mpc_velocity
from spray_planner.potential_field import PotentialFieldParams, predict_features, reduced_interaction
from spray_planner.servo import VisualServo

CAM = PinholeCamera.from_focal_length(1000, 1000, 0.010, 10e-6)
S_STAR = np.array([493.0, 582.0, 262.0])
DEPTH = 0.14
T = 1.0 / 30.0
V_T = np.array([0.0, -0.35, 0.0])  # the crop's velocity in the camera frame
# A well-conditioned arm: joint i drives the camera's axis i, at these rates (m/rad)
J = np.diag([0.4, 0.5, 0.3])
FREE = JointLimits(
    q=np.zeros(3), q_min=-np.full(3, 3.0), q_max=np.full(3, 3.0), qd_max=np.full(3, 50.0), qdd_max=np.full(3, 1e4)
)
ARM = JointLimits(q=np.zeros(3), q_min=-np.full(3, 3.0), q_max=np.full(3, 3.0), qd_max=np.full(3, 2.0),
                  qdd_max=np.array([6.0, 8.0, 8.0]))  # fmt: skip


def command(s, joints=FREE, lead=None, region=None, **params):
    return mpc_velocity(CAM, s, S_STAR, DEPTH, V_T, J, joints, T, lead or Lead(), region, MpcParams(**params))


def test_one_frame_without_limits_is_the_deadbeat_step():
    """Horizon 1, no smoothing, no terminal term: the features land on s* in one frame, r = −(T L)⁻¹ (s − s*)."""
    s = np.array([520.0, 560.0, 250.0])
    out = command(s, horizon=1, smoothness=0.0, terminal=0.0)
    L = reduced_interaction(CAM, s, DEPTH, 3)
    np.testing.assert_allclose(out.twist, V_T - np.linalg.solve(T * L, s - S_STAR), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(out.predicted[0], S_STAR, atol=1e-6)


def test_the_prediction_matches_the_exact_camera_model_for_the_planned_motion():
    """Its linear model of the features against predict_features (the exact similarity of a parallel target) along
    the planned relative displacement: within a pixel while the displacement is a few mm."""
    s = np.array([500.0, 575.0, 259.0])
    out = command(s, joints=ARM, lead=Lead(velocity=V_T))  # the camera moving with the crop
    r = out.twist - V_T  # the first frame's relative velocity
    exact = predict_features(CAM, s, DEPTH, r * T)
    assert np.max(np.abs(exact - s)) > 2.0  # it does move the features
    np.testing.assert_allclose(out.predicted[0], exact, atol=0.1)


def test_at_the_goal_with_the_crop_it_moves_with_the_crop():
    out = command(S_STAR.copy(), joints=ARM, lead=Lead(velocity=V_T))
    np.testing.assert_allclose(out.twist, V_T, atol=1e-6)


def test_the_lead_moves_the_start_by_the_motion_in_flight():
    """Features that the commands in flight carry exactly onto s* (the camera moving with the crop after them):
    nothing more to do, the command is the crop's velocity; without the lead the same features ask for motion."""
    L = reduced_interaction(CAM, S_STAR, DEPTH, 3)
    d = np.array([0.004, -0.003, 0.0])
    s = S_STAR - L @ (d - V_T * 0.1)
    lead = Lead(delay=0.1, displacement=d, velocity=V_T)
    np.testing.assert_allclose(command(s, joints=ARM, lead=lead).twist, V_T, atol=2e-3)
    assert np.linalg.norm(command(s, joints=ARM, lead=Lead(velocity=V_T)).twist - V_T) > 0.02


def test_the_joints_change_speed_within_the_drivers_rate_limit_and_use_it():
    s = np.array([700.0, 400.0, 262.0])  # far off: the unconstrained answer is a jump in speed
    out = command(s, joints=ARM, lead=Lead(velocity=V_T), accel_share=0.9)
    dq = np.linalg.solve(J, out.twist - V_T)  # from the joints' speed now (with the crop)
    limit = 0.9 * ARM.qdd_max * T
    assert np.all(np.abs(dq) <= limit + 1e-9)
    assert np.max(np.abs(dq) / limit) > 0.99  # time-optimal: at least one joint at its bound


def test_the_joints_stay_within_their_speed():
    s = np.array([900.0, 100.0, 262.0])
    slow = JointLimits(ARM.q, ARM.q_min, ARM.q_max, np.full(3, 1.0), np.full(3, 1e4))  # the crop's speed needs 0.7
    out = command(s, joints=slow, lead=Lead(velocity=V_T), speed_share=1.0)
    qd = np.abs(np.linalg.solve(J, out.twist))
    assert np.all(qd <= 1.0 + 1e-9) and np.max(qd) > 0.99


def test_the_range_and_the_view_bound_the_planned_motion():
    """s* beyond the field-of-view region and a joint near its range's end towards the goal: the predicted centroid
    stays in the region and the planned joints in the range less the margin."""
    s = np.array([780.0, 582.0, 262.0])  # s* at u = 493: the camera must move +x (joint 0 up)
    region = (760.0, 1000.0, 0.0, 1000.0)
    out = command(s, joints=ARM, lead=Lead(velocity=V_T), region=region)
    assert np.all(out.predicted[:, 0] >= 760.0 - 1e-3) and not out.broken
    near = JointLimits(np.array([0.9, 0.0, 0.0]), ARM.q_min, np.array([0.92, 3.0, 3.0]), ARM.qd_max, ARM.qdd_max)
    out = command(np.array([700.0, 582.0, 262.0]), joints=near, lead=Lead(velocity=V_T), joint_margin=0.0)
    r = out.twist - V_T
    assert 0.9 + T * np.linalg.solve(J, r + V_T)[0] <= 0.92 + 1e-9


def test_a_view_constraint_the_momentum_breaks_is_broken_and_reported():
    """Moving fast towards the region's edge with no room to stop: infeasible with the view, so the soft bound is
    broken, and reported."""
    s = np.array([765.0, 582.0, 262.0])
    L = reduced_interaction(CAM, s, DEPTH, 3)
    towards_edge = V_T + np.linalg.solve(L, np.array([-3000.0, 0.0, 0.0]))  # the centroid at -3000 px/s
    out = command(s, joints=ARM, lead=Lead(velocity=towards_edge), region=(760.0, 1000.0, 0.0, 1000.0))
    assert out.broken


def _closed_loop(controller, frames=40, latency_frames=2, qdd=ARM.qdd_max):
    """The exact camera model; the arm follows each command `latency_frames` frames later, its joints' speed changing
    by at most qdd·T per frame (the driver's rate limit, the change scaled as a whole); the crop moves at V_T."""
    s, depth = np.array([560.0, 520.0, 250.0]), DEPTH * 262.0 / 250.0
    w = V_T.copy()  # the camera moving with the crop
    sent = [V_T.copy()] * latency_frames
    errors = []
    for _ in range(frames):
        errors.append(float(np.max(np.abs(s[:2] - S_STAR[:2]))))
        lead = Lead(latency_frames * T, _in_flight(w, sent, qdd), sent[-1])
        sent.append(np.asarray(controller(s, depth, lead), dtype=float))
        target = sent.pop(0)
        dq = np.linalg.solve(J, target - w)
        w = w + J @ (dq * min(1.0, float(np.min(qdd * T / np.maximum(np.abs(dq), 1e-12)))))
        relative = (w - V_T) * T
        s = predict_features(CAM, s, depth, relative)
        depth -= relative[2]
    return np.array(errors)


def _in_flight(w, sent, qdd):
    """The camera's displacement over the commands still in flight, each reached at the rate limit."""
    d = np.zeros(3)
    for target in sent:
        dq = np.linalg.solve(J, target - w)
        w = w + J @ (dq * min(1.0, float(np.min(qdd * T / np.maximum(np.abs(dq), 1e-12)))))
        d += w * T
    return d


def test_in_a_closed_loop_with_latency_it_converges_sooner_than_ibvs_without_overshoot():
    """Against the IBVS at the planner's gain (8/s) with the feed-forward on the same loop, from 67 px off: the MPC
    settles within 2 px for good within 6 frames more than the latency, the IBVS, which swings through s*, much
    later."""
    mpc = _closed_loop(lambda s, depth, lead: command(s, joints=ARM, lead=lead).twist)
    ibvs = _closed_loop(lambda s, depth, lead: ibvs_velocity(CAM, s, S_STAR, depth, 8.0, V_T))

    def settled(errors):  # the first frame from which every error is within 2 px
        outside = np.flatnonzero(errors >= 2.0)
        return int(outside[-1]) + 1 if outside.size else 0

    assert mpc[0] > 60.0 and settled(mpc) <= 2 + 6
    assert settled(mpc) + 5 < settled(ibvs) and np.max(ibvs[settled(mpc) :]) > 10.0


def test_bad_input_is_refused_and_the_servo_needs_the_joints():
    with pytest.raises(InvalidInputError):
        command(np.array([np.nan, 500.0, 250.0]))
    with pytest.raises(InvalidInputError):
        mpc_velocity(CAM, S_STAR, S_STAR, DEPTH, V_T, np.eye(2), FREE, T)
    with pytest.raises(InvalidInputError):
        MpcParams(accel_share=0.0)
    with pytest.raises(InvalidInputError):
        VisualServo(CAM, "mpc", 8.0, PotentialFieldParams(dof=4))
    with pytest.raises(InvalidInputError):
        VisualServo(CAM, "mpc", 8.0, PotentialFieldParams(dof=3)).command(0.0, S_STAR, S_STAR, DEPTH, V_T, V_T)


@pytest.mark.slow  # a closed-loop run
def test_as_the_graphs_method_it_servoes_every_leaf_of_a_row_to_an_effective_spray(monkeypatch):
    """method=mpc in the whole closed loop (rendered images, segmentation, the task, the driver, the simulated arm):
    the servo's commands are the MPC's, on every TARGET frame of the leaves, and every leaf is sprayed on target."""
    from spray_eval import closed_loop, configuration
    from spray_planner import servo

    calls = []

    def counted(*args, **kwargs):
        calls.append(args[1])  # the features servoed
        return mpc_velocity(*args, **kwargs)

    monkeypatch.setattr(servo, "mpc_velocity", counted)
    res = closed_loop.run(
        closed_loop.LoopConfig(seed=3, overrides={"row": {"num_leaves": 3}}), configuration.resolve(["method=mpc"])
    )
    assert res.settings["planner"]["method"] == "mpc" and len(calls) >= 3 * 3  # a few frames per leaf at least
    assert [lf["reason"] for lf in res.leaves] == [""] * 3, res.leaves
    assert res.constraints["hard_stop_hits"] == 0
