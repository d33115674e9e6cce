"""L_s against finite differences of features measured on rendered images of a leaf, and analytic cases."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.interaction import (
    ARM_DOF_COLUMNS,
    interaction_matrix,
    parallel_target_interaction,
    reduced_interaction_matrix,
)
from spray_core.moments import features_from_mask, features_from_moments
from spray_core.scene import Leaf, leaf_outline, projected_moments, render_mask

CAM = PinholeCamera.from_focal_length(1000, 1000, 0.010, 10e-6)
DEPTH = 0.5
# Camera looking straight down from DEPTH above the leaf plane (z = 0), the leaf off-centre in the image so that
# every coupling term of L_s is exercised.
CAMERA_POSE = tf.make_transform(tf.rot_x(np.pi), [-0.06, 0.04, DEPTH])
LEAF = Leaf(leaf_outline(0.13, np.random.default_rng(11)), [0.0, 0.0, 0.0], yaw=0.7)


def _camera_moved(j: int, h: float) -> np.ndarray:
    """Camera pose after the unit twist j (vx, vy, vz, ωx, ωy, ωz in the optical frame) applied for time h."""
    delta = np.eye(4)
    if j < 3:
        delta[j, 3] = h
    else:
        axis = np.zeros(3)
        axis[j - 3] = 1.0
        delta[:3, :3] = [tf.rot_x, tf.rot_y, tf.rot_z][j - 3](h)
    return CAMERA_POSE @ delta


def _measured(T) -> np.ndarray:
    f = features_from_mask(render_mask(CAM, T, [LEAF.world_polygon()]))
    return np.array([f.xg, f.yg, f.size, f.orientation])


def test_interaction_matrix_matches_finite_differences_on_rendered_images():
    moments = projected_moments(CAM, CAMERA_POSE, LEAF.world_polygon())
    L = interaction_matrix(moments, CAM, DEPTH, with_orientation=True)
    steps = [0.004, 0.004, 0.015, 0.006, 0.006, 0.03]  # m, m, m, rad, rad, rad: a few pixels of motion
    for j, h in enumerate(steps):
        fd = (_measured(_camera_moved(j, h)) - _measured(_camera_moved(j, -h))) / (2 * h)
        # Tolerance: 3 % of the column plus the pixel quantisation of the mask divided by the step.
        tol = 0.03 * np.abs(L[:, j]) + np.array([0.05, 0.05, 0.1, 0.001]) / h
        assert np.all(np.abs(fd - L[:, j]) <= tol), f"column {j}: finite differences {fd} vs L {L[:, j]}"


def test_interaction_matrix_matches_exact_polygon_derivatives():
    """The same check without rasterisation: exact polygon moments, tight tolerance."""

    def exact(T):
        f = features_from_moments(projected_moments(CAM, T, LEAF.world_polygon()))
        return np.array([f.xg, f.yg, f.size, f.orientation])

    L = interaction_matrix(projected_moments(CAM, CAMERA_POSE, LEAF.world_polygon()), CAM, DEPTH, with_orientation=True)
    for j in range(6):
        h = 1e-5
        fd = (exact(_camera_moved(j, h)) - exact(_camera_moved(j, -h))) / (2 * h)
        np.testing.assert_allclose(fd, L[:, j], rtol=1e-4, atol=1e-4)


def test_closed_form_four_dof_matrix_equals_the_general_one():
    moments = projected_moments(CAM, CAMERA_POSE, LEAF.world_polygon())
    f = features_from_moments(moments)
    general = reduced_interaction_matrix(interaction_matrix(moments, CAM, DEPTH))
    closed = parallel_target_interaction(f.vector(), CAM, DEPTH)
    assert ARM_DOF_COLUMNS == (0, 1, 2, 5)
    np.testing.assert_allclose(general, closed, rtol=1e-9, atol=1e-9)
    # Analytic entries: lateral translation shifts the centroid by f/Z per metre; s3 scales as 1/Z.
    assert closed[0, 0] == pytest.approx(-CAM.fx / DEPTH)
    assert closed[2, 2] == pytest.approx(f.size / DEPTH)


def test_bad_depth_raises():
    moments = projected_moments(CAM, CAMERA_POSE, LEAF.world_polygon())
    with pytest.raises(InvalidInputError):
        interaction_matrix(moments, CAM, 0.0)
    with pytest.raises(InvalidInputError, match="non-finite"):
        parallel_target_interaction([1.0, 2.0, 3.0], CAM, float("nan"))
