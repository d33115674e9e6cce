"""Unit tests of spray_core.arm_model: kinematics, Jacobians, IK and the spray workspace."""

import numpy as np
import pinocchio
import pytest

from spray_core import arm_model

ACTIVE_JOINTS, ARM_MOUNT_HEIGHT = arm_model.ACTIVE_JOINTS, arm_model.ARM_MOUNT_HEIGHT
CAMERA_FRAME, NOZZLE_FRAME = arm_model.CAMERA_FRAME, arm_model.NOZZLE_FRAME
Q_MIN, Q_MAX, QD_MAX, QDD_MAX = arm_model.Q_MIN, arm_model.Q_MAX, arm_model.QD_MAX, arm_model.QDD_MAX
ArmModel = arm_model.ArmModel

TOOL_FRAMES = (CAMERA_FRAME, NOZZLE_FRAME, "hand_camera_link", "tool_flange")


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


def random_configurations(n, seed, inset=0.05):
    rng = np.random.default_rng(seed)
    return rng.uniform(Q_MIN + inset, Q_MAX - inset, size=(n, 4))


def tool_yaw(rotation_nozzle):
    return np.arctan2(rotation_nozzle[1, 0], rotation_nozzle[0, 0])


# ------------------------------------------------------------------------------------------ model / URDF
def test_urdf_loads_with_passive_joint_and_frames(arm):
    assert arm_model.URDF_PATH.is_file()
    assert arm.model.nq == 5 and arm.model.nv == 5  # 4 active + passive wrist pitch, mimic ignored
    for name in (*ACTIVE_JOINTS, arm_model.PASSIVE_JOINT):
        assert arm.model.existJointName(name)
    for frame in ("arm_base_link", *TOOL_FRAMES):
        assert arm.model.existFrame(frame)


def test_urdf_limits_match_module_constants(arm):
    for i, name in enumerate(ACTIVE_JOINTS):
        jid = arm.model.getJointId(name)
        iq, iv = arm.model.joints[jid].idx_q, arm.model.joints[jid].idx_v
        assert arm.model.lowerPositionLimit[iq] == pytest.approx(Q_MIN[i], abs=1e-12)
        assert arm.model.upperPositionLimit[iq] == pytest.approx(Q_MAX[i], abs=1e-12)
        assert arm.model.velocityLimit[iv] == pytest.approx(QD_MAX[i])
        assert arm.model.effortLimit[iv] > 0.0
    assert np.all(QD_MAX > 0) and np.all(QDD_MAX > 0)


def test_geometry_read_from_urdf(arm):
    assert arm.upper_arm_length == pytest.approx(0.22)
    assert arm.forearm_length == pytest.approx(0.22)
    assert np.allclose(arm.shoulder_offset, [0.0, 0.10])
    assert np.allclose(arm.wrist_offset, [0.02, -0.04])
    reach = arm.upper_arm_length + arm.forearm_length + arm.wrist_offset[0]
    assert reach == pytest.approx(0.46)
    assert 0.35 <= ARM_MOUNT_HEIGHT <= 0.45


def test_full_configuration_sets_passive_joint(arm):
    q = np.array([0.1, -1.0, 1.3, 0.4])
    full = arm.full_configuration(q)
    names = (*ACTIVE_JOINTS, "wrist_pitch")
    idx = {name: arm.model.joints[arm.model.getJointId(name)].idx_q for name in names}
    assert [full[idx[n]] for n in ACTIVE_JOINTS] == pytest.approx(list(q))
    assert full[idx["wrist_pitch"]] == pytest.approx(-(q[1] + q[2]))


def test_sign_conventions(arm):
    # q2 < 0 raises the upper arm: the elbow (origin of forearm_link) is above the shoulder.
    _, elbow = arm.frame_pose([0.0, -0.5, 1.0, 0.0], "forearm_link")
    assert elbow[2] == pytest.approx(0.10 + 0.22 * np.sin(0.5))
    assert elbow[0] == pytest.approx(0.22 * np.cos(0.5))
    # q3 > 0 folds the forearm down: more elbow lowers the nozzle.
    z_low = arm.nozzle_pose([0.0, -1.0, 1.6, 0.0])[1][2]
    z_high = arm.nozzle_pose([0.0, -1.0, 1.2, 0.0])[1][2]
    assert z_low < z_high
    # q1 < 0 turns the arm to the right (y < 0).
    assert arm.nozzle_pose([-1.0, -1.0, 1.4, 0.0])[1][1] < 0.0


# ------------------------------------------------------------------------------------------ orientations
@pytest.mark.parametrize("q", random_configurations(20, seed=1))
def test_tool_stays_level_and_camera_looks_down(arm, q):
    r_cam, _ = arm.camera_pose(q)
    assert np.allclose(r_cam[:, 2], [0.0, 0.0, -1.0], atol=1e-12)
    r_noz, _ = arm.nozzle_pose(q)
    assert np.allclose(r_noz[:, 2], [0.0, 0.0, -1.0], atol=1e-12)
    for reference in ("base", "camera"):
        jac = arm.camera_jacobian(q, reference=reference)
        assert np.allclose(jac[3:5], 0.0, atol=1e-12), reference
        assert np.array_equal(arm.reduced_camera_jacobian(q, reference=reference), jac[[0, 1, 2, 5]])
    # The tool yaw rate is q1' + q4'; about the downward optical axis it is the opposite.
    assert np.allclose(arm.camera_jacobian(q, reference="base")[5], [1.0, 0.0, 0.0, 1.0], atol=1e-12)
    assert np.allclose(arm.camera_jacobian(q, reference="camera")[5], [-1.0, 0.0, 0.0, -1.0], atol=1e-12)


def test_camera_mounting_convention(arm):
    # Documented: at q1 = q4 = 0, image u (optical x) = base -y, image v (optical y) = base -x.
    r_cam, p_cam = arm.camera_pose([0.0, -1.0, 1.4, 0.0])
    assert np.allclose(r_cam, [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12)
    # For any tool yaw psi = q1 + q4: u = (sin psi, -cos psi, 0), v = (-cos psi, -sin psi, 0).
    q = np.array([-0.7, -1.1, 1.5, 1.2])
    psi = q[0] + q[3]
    r_cam, p_cam = arm.camera_pose(q)
    assert np.allclose(r_cam[:, 0], [np.sin(psi), -np.cos(psi), 0.0], atol=1e-12)
    assert np.allclose(r_cam[:, 1], [-np.cos(psi), -np.sin(psi), 0.0], atol=1e-12)
    # Camera at (-0.011, -0.018) m in the flange's x, y from the nozzle tip, at the same height; the nozzle is at
    # optical (-0.018, -0.011, 0) = NOZZLE_IN_CAMERA.
    r_noz, p_noz = arm.nozzle_pose(q)
    flange_offset = np.array([-0.011, -0.018])
    c, s_ = np.cos(psi), np.sin(psi)
    expected = np.array(
        [c * flange_offset[0] - s_ * flange_offset[1], s_ * flange_offset[0] + c * flange_offset[1], 0.0]
    )
    assert np.allclose(p_cam - p_noz, expected, atol=1e-12)
    assert np.allclose(r_cam.T @ (p_noz - p_cam), arm_model.NOZZLE_IN_CAMERA, atol=1e-12)
    assert tool_yaw(r_noz) == pytest.approx(psi)
    r_body, p_body = arm.frame_pose(q, "hand_camera_link")
    assert np.allclose(p_body, p_cam)
    assert np.allclose(r_body[:, 0], r_cam[:, 2], atol=1e-12)  # REP-103 body x = optical z


# --------------------------------------------------------------------------------------------- Jacobians
def finite_difference_jacobian(arm, q, frame, reference, h=1e-6):
    jac = np.zeros((6, 4))
    r0, _ = arm.frame_pose(q, frame)
    for i in range(4):
        dq = np.zeros(4)
        dq[i] = h
        r_plus, p_plus = arm.frame_pose(q + dq, frame)
        r_minus, p_minus = arm.frame_pose(q - dq, frame)
        v = (p_plus - p_minus) / (2 * h)
        if reference == "base":
            w = pinocchio.log3(r_plus @ r_minus.T) / (2 * h)
        else:
            v = r0.T @ v
            w = pinocchio.log3(r_minus.T @ r_plus) / (2 * h)
        jac[:, i] = np.concatenate([v, w])
    return jac


@pytest.mark.parametrize("reference", ["camera", "base"])
@pytest.mark.parametrize("frame", [CAMERA_FRAME, NOZZLE_FRAME])
def test_jacobian_matches_finite_differences(arm, reference, frame):
    for q in random_configurations(8, seed=2):
        jac = arm.camera_jacobian(q, frame=frame, reference=reference)
        assert jac.shape == (6, 4)
        expected = finite_difference_jacobian(arm, q, frame, reference)
        assert np.allclose(jac, expected, atol=1e-7), (q, jac - expected)


def test_jacobian_rejects_bad_reference_and_frame(arm):
    q = np.array([0.0, -1.0, 1.4, 0.0])
    with pytest.raises(ValueError, match="reference"):
        arm.camera_jacobian(q, reference="world")
    with pytest.raises(ValueError, match="unknown frame"):
        arm.frame_pose(q, "no_such_frame")


# ---------------------------------------------------------------------------------------------------- IK
@pytest.mark.parametrize("frame", [NOZZLE_FRAME, CAMERA_FRAME])
def test_ik_round_trip(arm, frame):
    for q in random_configurations(50, seed=3, inset=1e-6):
        r, p = arm.frame_pose(q, frame)
        yaw = tool_yaw(arm.nozzle_pose(q)[0])
        q_ik = arm.inverse_kinematics(p, yaw=yaw, frame=frame)
        assert np.allclose(arm.frame_pose(q_ik, frame)[1], p, atol=1e-9)
        assert np.allclose(arm.frame_pose(q_ik, frame)[0], r, atol=1e-9)
        assert np.allclose(q_ik, q, atol=1e-9), (q, q_ik)


@pytest.mark.parametrize("frame", [NOZZLE_FRAME, CAMERA_FRAME])
def test_ik_many_matches_forward_kinematics_and_the_scalar_ik(arm, frame):
    yaw = 0.4
    qs = [q for q in random_configurations(60, seed=5, inset=1e-6)]
    # Same tool yaw for every row: set q4 from q1.
    qs = [np.array([q[0], q[1], q[2], (yaw - q[0] + np.pi) % (2 * np.pi) - np.pi]) for q in qs]
    points = np.array([arm.frame_pose(q, frame)[1] for q in qs])
    unreachable = np.array([[1.0, 0.0, 0.0], [0.0, 0.3, -1.5]])  # beyond the reach of the arm
    q_many = arm.inverse_kinematics_many(np.vstack([points, unreachable]), yaw=yaw, frame=frame)
    assert q_many.shape == (len(qs) + 2, 4)
    assert np.all(np.isnan(q_many[-2:]))
    for q, p, q_row in zip(qs, points, q_many[:-2], strict=True):
        assert np.allclose(arm.frame_pose(q_row, frame)[1], p, atol=1e-9)
        assert np.allclose(q_row, q, atol=1e-9)
        assert np.allclose(q_row, arm.inverse_kinematics(p, yaw=yaw, frame=frame, check_limits=False), atol=1e-12)
    assert np.allclose(arm.limit_margins(q_many[:-2]), [arm.limit_margins(q) for q in q_many[:-2]])
    with pytest.raises(ValueError, match="shape"):
        arm.inverse_kinematics_many(points[:, :2])
    with pytest.raises(ValueError, match="non-finite"):
        arm.limit_margins(q_many)  # the NaN rows


def test_ik_yaw_sets_wrist_roll(arm):
    _, p = arm.nozzle_pose([-0.5, -1.0, 1.4, 0.0])
    q = arm.inverse_kinematics(p, yaw=0.3)
    assert q[0] == pytest.approx(-0.5)
    assert q[3] == pytest.approx(0.8)  # q4 = yaw - q1
    # The nozzle is on the roll axis, so the yaw does not move it.
    assert np.allclose(arm.inverse_kinematics(p, yaw=2.0)[:3], q[:3])


def test_ik_seed_breaks_the_pi_tie(arm):
    _, p = arm.nozzle_pose([0.0, -1.0, 1.4, 0.0])
    assert arm.inverse_kinematics(p, yaw=np.pi, q_seed=[0, -1, 1.4, 3.0])[3] == pytest.approx(np.pi)
    assert arm.inverse_kinematics(p, yaw=np.pi, q_seed=[0, -1, 1.4, -3.0])[3] == pytest.approx(-np.pi)


def test_ik_unreachable_raises(arm):
    with pytest.raises(ValueError, match="out of reach"):
        arm.inverse_kinematics([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="out of reach"):
        arm.inverse_kinematics([0.0, 0.0, -0.2])  # on the waist axis
    # Inside the 2-link annulus but behind the robot: the waist limit is violated.
    with pytest.raises(ValueError, match="joint limits"):
        arm.inverse_kinematics([-0.30, 0.0, -0.1])
    # Too close to the waist axis for the elbow range (q3 would exceed 2.0).
    with pytest.raises(ValueError, match="joint limits"):
        arm.inverse_kinematics([0.15, 0.0, -0.1])
    with pytest.raises(ValueError, match="not attached to the tool"):
        arm.inverse_kinematics([0.3, 0.0, 0.0], frame="forearm_link")


@pytest.mark.parametrize(
    "call",
    [
        lambda a: a.inverse_kinematics([np.nan, 0.0, 0.0]),
        lambda a: a.inverse_kinematics([0.3, 0.0, -0.1], yaw=np.inf),
        lambda a: a.inverse_kinematics([0.3, 0.0, -0.1], q_seed=[0, np.nan, 1, 0]),
        lambda a: a.frame_pose([0.0, -1.0, np.inf, 0.0], NOZZLE_FRAME),
        lambda a: a.camera_jacobian([np.nan, -1.0, 1.4, 0.0]),
        lambda a: a.limit_margins([np.nan, -1.0, 1.4, 0.0]),
        lambda a: a.within_limits([0.0, -1.0, 1.4, 0.0], margin=np.nan),
    ],
)
def test_non_finite_input_raises(arm, call):
    with pytest.raises(ValueError, match="non-finite"):
        call(arm)


@pytest.mark.parametrize(
    "call",
    [
        lambda a: a.inverse_kinematics([0.3, 0.0]),
        lambda a: a.frame_pose([0.0, -1.0, 1.4], NOZZLE_FRAME),
        lambda a: a.full_configuration(np.zeros(5)),
        lambda a: a.reduced_camera_jacobian(np.zeros((4, 1))),
    ],
)
def test_wrong_shape_raises(arm, call):
    with pytest.raises(ValueError, match="shape"):
        call(arm)


# --------------------------------------------------------------------------------------- spray workspace
def spray_heights():
    """Nozzle heights above ground of the paper's rule h = h1 + 2.8 d over the canopy/leaf-size range."""
    h1, d = np.meshgrid(np.linspace(0.05, 0.25, 5), np.linspace(0.03, 0.06, 4))
    return (h1 + 2.8 * d).ravel()


def assert_reachable_with_margin(arm, radii, heights, azimuths, yaw_offsets, margin=0.15):
    worst = np.inf
    for r in radii:
        for h in heights:
            for az in azimuths:
                target = np.array([r * np.cos(az), r * np.sin(az), h - ARM_MOUNT_HEIGHT])
                for dyaw in yaw_offsets:
                    q = arm.inverse_kinematics(target, yaw=az + dyaw)
                    assert np.allclose(arm.nozzle_pose(q)[1], target, atol=1e-9)
                    worst = min(worst, arm.limit_margins(q).min())
                    # 1e-9: the azimuth sector ends exactly 0.15 rad inside the waist limits.
                    ok = arm.within_limits(q, margin=margin - 1e-9)
                    assert ok, (r, h, az, dyaw, q, arm.limit_margins(q))
    return worst


def test_spray_heights_inside_documented_region():
    heights = spray_heights()
    assert arm_model.REACH_HEIGHT[0] <= heights.min() and heights.max() <= arm_model.REACH_HEIGHT[1]


def test_spray_region_reachable_with_margin(arm):
    # Every spray height, over the documented radial band and azimuth sector, with yaws up to +-(pi - 0.2).
    radii = np.linspace(*arm_model.REACH_RADIUS, 5)
    heights = np.concatenate([np.linspace(*arm_model.REACH_HEIGHT, 8), spray_heights()])
    azimuths = np.linspace(*arm_model.REACH_AZIMUTH, 7)
    yaw_offsets = (0.0, 1.5, -(np.pi - 0.2))
    worst = assert_reachable_with_margin(arm, radii, heights, azimuths, yaw_offsets)
    assert worst >= 0.15 - 1e-9


def test_central_spray_region_is_wider(arm):
    # Central canopies (nozzle 0.20-0.35 m above ground): radial band 0.29-0.38 m with the same margin.
    assert_reachable_with_margin(
        arm, np.linspace(0.29, 0.38, 7), np.linspace(0.20, 0.35, 7), np.linspace(-1.55, 0.35, 5), (0.0,)
    )


def test_workspace_boundary_is_where_documented(arm):
    # The paper's narrow elbow range leaves no solution close to the waist or far out, at any spray height.
    for h in (0.15, 0.30, 0.40):
        for r in (0.19, 0.43):
            with pytest.raises(ValueError):
                arm.inverse_kinematics([r, 0.0, h - ARM_MOUNT_HEIGHT])


# ------------------------------------------------------------------------------------------------ limits
def test_limit_margins_analytic(arm):
    mid = 0.5 * (Q_MIN + Q_MAX)
    assert np.allclose(arm.limit_margins(mid), 0.5 * (Q_MAX - Q_MIN))
    assert arm.within_limits(mid, margin=0.5)
    assert not arm.within_limits(mid, margin=0.56)  # half the waist range is 1.1, of q3 0.55

    assert np.allclose(arm.limit_margins(Q_MIN), 0.0)
    assert arm.within_limits(Q_MIN) and arm.within_limits(Q_MAX)
    assert not arm.within_limits(Q_MIN, margin=1e-3)

    q = np.array([0.6, -2.1, 1.0, 0.0])  # waist 0.1 above its max, shoulder 0.1 below its min
    assert np.allclose(arm.limit_margins(q), [-0.1, -0.1, 0.1, np.pi])
    assert not arm.within_limits(q)
    assert arm.within_limits(np.array([0.0, -1.0, 1.4, 3.0]), margin=0.14)
    assert not arm.within_limits(np.array([0.0, -1.0, 1.4, 3.0]), margin=0.15)
