"""The improved potential field (eq. 6-15): barriers, forces as negative gradients, the plan's convergence."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.arm_model import CAMERA_FRAME, Q_MAX, Q_MIN, ArmModel
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.moments import features_from_moments
from spray_core.scene import Leaf, leaf_outline, projected_moments
from spray_planner.potential_field import (
    ArmInterface,
    PotentialFieldParams,
    _barrier,
    feature_error,
    fov_image_force,
    fov_potential,
    fov_repulsion,
    joint_potential,
    joint_repulsion,
    joint_space_force,
    plan_trajectory,
    predict_features,
    reduced_interaction,
)

CAM = PinholeCamera.from_focal_length(1000, 1000, 0.010, 10e-6)
REGION = (200.0, 800.0, 200.0, 800.0)


def test_barriers_are_zero_in_the_safe_region_and_unbounded_at_the_border():
    assert fov_potential(500.0, 500.0, REGION, 100.0) == 0.0
    assert fov_potential(300.0, 700.0, REGION, 100.0) == 0.0  # band edges
    assert np.all(fov_image_force(500.0, 650.0, REGION, 100.0) == 0.0)
    values = [fov_potential(200.0 + d, 500.0, REGION, 100.0) for d in (50.0, 10.0, 1.0, 1e-3, 1e-6)]
    assert all(b > a for a, b in zip(values, values[1:], strict=False))  # grows towards the border
    assert values[-1] > 1e5
    assert fov_potential(199.0, 500.0, REGION, 100.0) == np.inf
    assert joint_potential(Q_MIN[:3] + 0.5, Q_MIN[:3], Q_MAX[:3], 0.3) == 0.0
    assert joint_potential([Q_MIN[0] + 1e-6, -1.0, 1.5], Q_MIN[:3], Q_MAX[:3], 0.3) > 0.05
    # The barrier and its slope vanish at the band's inner edge (C1 joint with the safe region).
    x = np.array([300.0 - 1e-4, 300.0 + 1e-4])
    assert np.all(np.abs(_barrier(x, 200.0, 800.0, 100.0)) < 1e-7)


@pytest.mark.parametrize("u", [201.0, 230.0, 299.0, 701.0, 777.0, 799.5])
def test_fov_force_is_the_negative_gradient(u):
    h = 1e-4
    grad = (fov_potential(u + h, 500.0, REGION, 100.0) - fov_potential(u - h, 500.0, REGION, 100.0)) / (2 * h)
    assert fov_image_force(u, 500.0, REGION, 100.0)[0] == pytest.approx(-grad, rel=1e-5, abs=1e-7)
    # ... and it pushes back into the region.
    assert np.sign(fov_image_force(u, 500.0, REGION, 100.0)[0]) == (1.0 if u < 500 else -1.0)


@pytest.mark.parametrize("offset", [0.01, 0.1, 0.29])
def test_joint_force_is_the_negative_gradient(offset):
    for i, (lo, hi) in enumerate(zip(Q_MIN[:3], Q_MAX[:3], strict=True)):
        for qi in (lo + offset, hi - offset):
            q = np.array([-0.6, -1.0, 1.45])
            q[i] = qi
            h = 1e-6
            qp, qm = q.copy(), q.copy()
            qp[i] += h
            qm[i] -= h
            grad = joint_potential(qp, Q_MIN[:3], Q_MAX[:3], 0.3) - joint_potential(qm, Q_MIN[:3], Q_MAX[:3], 0.3)
            grad /= 2 * h
            f = joint_space_force(q, Q_MIN[:3], Q_MAX[:3], 0.3)
            assert f[i] == pytest.approx(-grad, rel=1e-4, abs=1e-8)
            assert np.sign(f[i]) == (1.0 if qi == lo + offset else -1.0)


def _leaf_view(camera_position, yaw=0.0, leaf_yaw=0.3):
    leaf = Leaf(leaf_outline(0.1, np.random.default_rng(4)), [0.0, 0.0, 0.0], yaw=leaf_yaw)
    T = tf.make_transform(tf.rot_z(yaw) @ tf.rot_x(np.pi), camera_position)
    return leaf, T, features_from_moments(projected_moments(CAM, T, leaf.world_polygon())).vector(4)


def test_predicted_features_match_the_projection():
    leaf, T, s = _leaf_view([0.05, -0.03, 0.5])
    for d in ([0.02, -0.01, 0.1, 0.0], [-0.03, 0.04, -0.05, 0.3], [0.0, 0.0, 0.2, -0.5]):
        delta = tf.make_transform(tf.rot_z(d[3]), d[:3])  # a move in the current optical frame
        f = features_from_moments(projected_moments(CAM, T @ delta, leaf.world_polygon())).vector(4)
        pred = predict_features(CAM, s, 0.5, np.array(d))
        np.testing.assert_allclose(pred[:3], f[:3], atol=1e-6)
        assert feature_error(pred, f)[3] == pytest.approx(0.0, abs=1e-9)


def test_fov_repulsion_moves_the_centroid_back_inside():
    params = PotentialFieldParams()
    s = np.array([215.0, 500.0, 262.0])
    L = reduced_interaction(CAM, s, 0.49)
    step = fov_repulsion(L, s, params)
    assert predict_features(CAM, s, 0.49, step)[0] > s[0]
    assert np.all(fov_repulsion(L, np.array([500.0, 500.0, 262.0]), params) == 0.0)


def test_joint_repulsion_moves_the_arm_away_from_its_limit():
    arm = ArmModel()
    q = np.array([-0.6, -1.1, Q_MAX[2] - 0.05, 0.0])  # elbow almost fully folded
    J = arm.reduced_camera_jacobian(q, reference="camera")[:3, :3]
    params = PotentialFieldParams()
    step = joint_repulsion(J, q[:3], Q_MIN[:3], Q_MAX[:3], params)
    R, p = arm.camera_pose(q)
    p_new = p + R @ (0.01 * step / np.linalg.norm(step))
    q_new = arm.inverse_kinematics(p_new, yaw=q[0] + q[3], frame=CAMERA_FRAME, check_limits=False)
    assert q_new[2] < q[2]


def test_plan_reaches_the_goal_without_chattering():
    params = PotentialFieldParams(use_joint_limits=False)
    s0 = np.array([650.0, 420.0, 200.0])
    s_star = np.array([493.0, 582.0, 262.0])
    plan = plan_trajectory(CAM, s0, 0.49 * 262.0 / 200.0, s_star, np.zeros(3), params)
    assert plan.converged
    assert np.max(np.abs(plan.waypoints[-1] - s_star)) < params.goal_tolerance
    errors = np.linalg.norm(plan.waypoints - s_star, axis=1)
    assert np.all(np.diff(errors) <= 1e-9)  # monotone: no overshoot, no oscillation around the goal
    steps = np.linalg.norm(np.diff(plan.displacements, axis=0), axis=1)
    assert np.all(steps <= params.step_max + 1e-12)
    assert len(plan.waypoints) < 60


def test_plan_keeps_the_centroid_in_the_region_when_the_goal_is_near_its_border():
    params = PotentialFieldParams(use_joint_limits=False)
    s_star = np.array([780.0, 500.0, 262.0])  # inside the band: attraction and repulsion meet
    plan = plan_trajectory(CAM, np.array([500.0, 500.0, 262.0]), 0.49, s_star, np.zeros(3), params)
    assert np.all(plan.waypoints[:, 0] < 800.0)
    no_fov = plan_trajectory(
        CAM,
        np.array([500.0, 500.0, 262.0]),
        0.49,
        s_star,
        np.zeros(3),
        PotentialFieldParams(use_joint_limits=False, use_fov=False),
    )
    assert no_fov.waypoints[-1, 0] == pytest.approx(780.0, abs=0.5)
    assert plan.waypoints[-1, 0] < no_fov.waypoints[-1, 0] - 1.0  # the barrier holds it off


def test_plan_respects_the_joint_band_with_the_arm():
    arm = ArmModel()
    q0 = np.array([-0.6, -1.0, 1.45, 0.0])
    R0, p0 = arm.camera_pose(q0)

    def joints_at(d, k):
        try:
            return arm.inverse_kinematics(p0 + R0 @ d[:3], yaw=q0[0] + q0[3], frame=CAMERA_FRAME, check_limits=False)
        except ValueError:
            return None

    iface = ArmInterface(joints_at, lambda q: arm.reduced_camera_jacobian(q)[:3, :3], Q_MIN[:3], Q_MAX[:3])
    # A goal that asks for the elbow to fold past its limit: descend 0.3 m.
    s0 = np.array([500.0, 500.0, 200.0])
    s_star = np.array([500.0, 500.0, 200.0 * 0.5 / 0.2])
    plan = plan_trajectory(CAM, s0, 0.5, s_star, np.zeros(3), PotentialFieldParams(use_fov=False), iface)
    qs = np.array([joints_at(d, 0)[:3] for d in plan.displacements])
    assert np.all(qs < Q_MAX[:3]) and np.all(qs > Q_MIN[:3])
    free = plan_trajectory(
        CAM, s0, 0.5, s_star, np.zeros(3), PotentialFieldParams(use_fov=False, use_joint_limits=False)
    )
    q_free = [joints_at(d, 0) for d in free.displacements]
    assert any(q is None or np.any(q[:3] >= Q_MAX[:3]) or np.any(q[:3] <= Q_MIN[:3]) for q in q_free)


def camera_twist_by_finite_differences(arm: ArmModel, q, joint: int, h: float = 1e-6) -> np.ndarray:
    """(vx, vy, vz, wz) of the camera in its own frame per unit velocity of `joint`, from two poses."""
    R, p = arm.camera_pose(q)
    dq = np.zeros(4)
    dq[joint] = h
    R1, p1 = arm.camera_pose(np.asarray(q, float) + dq)
    turn = R.T @ R1
    return np.append(R.T @ (p1 - p) / h, np.arctan2(turn[1, 0], turn[0, 0]) / h)


@pytest.mark.parametrize("wrist_roll", [0.0, 0.3, 0.8, 1.4, -1.0])
def test_joint_limit_map_of_eq13_at_the_real_wrist_roll(wrist_roll):
    # The planner's joint interface at a pose of a spray run: its Jacobian of q1..q3, at the planned pose's own
    # wrist roll, against finite differences of the forward kinematics.
    from spray_core.robot import RobotGeometry
    from spray_planner.arm_bridge import ArmOnRobot

    arm = ArmModel()
    robot_arm = ArmOnRobot(arm, RobotGeometry.load().base_from_arm)
    q_now = np.array([-0.6, -1.0, 1.45, wrist_roll])
    iface = robot_arm.joint_interface(q_now, np.zeros(3), 1 / 30, dof=4)
    q = iface.joints_at(np.zeros(4), 0)
    np.testing.assert_allclose(q, q_now, atol=1e-6)  # every active joint, the wrist roll included
    J = iface.tool_jacobian(q)
    fd = np.column_stack([camera_twist_by_finite_differences(arm, q, j) for j in range(3)])
    np.testing.assert_allclose(J, fd, atol=2e-5)
    if abs(wrist_roll) > 0.2:  # the map taken at wrist roll 0 (the defect) is off by much more than that
        J_roll0 = arm.reduced_camera_jacobian(np.append(q[:3], 0.0))[:, :3]
        assert np.max(np.abs(J_roll0 - fd)) > 0.02


def test_bad_input_raises():
    params = PotentialFieldParams()
    with pytest.raises(InvalidInputError, match="non-finite"):
        plan_trajectory(CAM, np.array([np.nan, 1.0, 2.0]), 0.5, np.ones(3), np.zeros(3), params)
    with pytest.raises(InvalidInputError):
        plan_trajectory(CAM, np.ones(3), 0.5, np.ones(4), np.zeros(3), params)
    with pytest.raises(InvalidInputError):
        PotentialFieldParams(alpha1=0.0)
    with pytest.raises(InvalidInputError):
        predict_features(CAM, np.array([500.0, 500.0, 100.0]), 0.5, np.array([0.0, 0.0, 0.6]))


@pytest.mark.parametrize("v_rel", [np.zeros(3), np.array([0.05, -0.1, 0.0])])
def test_a_lazy_plan_read_step_by_step_is_the_complete_plan(v_rel):
    """The servo reads its plan one step per frame (`lazy=True`): the same waypoints and rates as the plan
    computed at once, and only as many steps computed as were read."""
    params = PotentialFieldParams(use_joint_limits=False)
    s0, s_star = np.array([650.0, 420.0, 200.0]), np.array([493.0, 582.0, 262.0])
    full = plan_trajectory(CAM, s0, 0.64, s_star, v_rel, params)
    lazy = plan_trajectory(CAM, s0, 0.64, s_star, v_rel, params, lazy=True)
    assert len(lazy.waypoints) == 1 and not lazy.done
    for k in range(5):
        assert np.array_equal(lazy.waypoint(k), full.waypoint(k))
        assert np.array_equal(lazy.waypoint_rate(k, params.visual_period), full.waypoint_rate(k, params.visual_period))
    assert len(lazy.waypoints) == 6 < len(full.waypoints)  # waypoint_rate(4) needs s_0* .. s_5*; nothing more
    n = len(full.waypoints)
    for k in range(5, n + 3):  # past the end: the last waypoint, zero rate
        assert np.array_equal(lazy.waypoint(k), full.waypoint(k))
        assert np.array_equal(lazy.waypoint_rate(k, params.visual_period), full.waypoint_rate(k, params.visual_period))
    assert lazy.done and lazy.converged == full.converged
    assert np.array_equal(lazy.displacements, full.displacements)
    assert all(np.array_equal(lazy.forces[key], full.forces[key]) for key in full.forces)
