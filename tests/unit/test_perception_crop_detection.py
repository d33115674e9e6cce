"""The crops of one scene image on the canopy plane (spray_perception.crop_detection) on rendered scene images,
against the leaves' true positions and diameters."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_perception import synthetic as syn
from spray_perception.crop_detection import detect_crops, intersect_plane
from spray_perception.segmentation import SegmentationConfig

CAM = syn.scene_camera()
T_BC = syn.scene_camera_extrinsics(height=0.7, forward=0.05, pitch_down=np.deg2rad(45.0))
H = 0.10  # canopy height
SEG = SegmentationConfig(scale=2, min_area=80.0)


def test_intersect_plane_analytic():
    """Camera 1 m above the plane looking straight down: pixel (cx + fx*a, cy + fy*b) hits (a, -b) * 1 m."""
    cam = PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0)
    down = tf.make_transform(np.diag([1.0, -1.0, -1.0]), (0.3, 0.2, 1.1))  # optical z = -z
    px = np.array([[320.0, 240.0], [320.0 + 500 * 0.2, 240.0 + 500 * 0.1], [0.0, 0.0]])
    pts = intersect_plane(cam, down, px, 0.1)
    np.testing.assert_allclose(pts[0], [0.3, 0.2, 0.1], atol=1e-12)
    np.testing.assert_allclose(pts[1], [0.5, 0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(pts[2], [0.3 - 0.64, 0.2 + 0.48, 0.1], atol=1e-12)
    # Forward camera at 45°: the optical axis meets the plane (h_cam - h) ahead; above the horizon: NaN.
    p = intersect_plane(CAM, T_BC, np.array([[CAM.cx, CAM.cy], [CAM.cx, 0.0]]), H)
    np.testing.assert_allclose(p[0], [0.05 + 0.6, 0.0, H], atol=1e-3)
    # A plane above a downward camera is behind it: no intersection.
    assert np.all(np.isnan(intersect_plane(cam, down, np.array([[320.0, 240.0]]), 2.0)))


def test_detections_positions_and_diameters():
    rng = np.random.default_rng(1)
    leaves = syn.leaf_row(rng, [0.55, 0.95, 1.4], H)
    img = syn.render_rgb(CAM, T_BC, leaves, rng, noise_sigma=4.0, blur_sigma=0.7)
    for seg in (SegmentationConfig(min_area=80.0), SEG):
        dets, _ = detect_crops(img, CAM, T_BC, H, seg)
        assert len(dets) == 3
        for det in dets:
            leaf = min(leaves, key=lambda lf: np.linalg.norm(lf.position - det.position))
            err = np.linalg.norm(det.position - leaf.position)
            assert err < 0.003, err  # well inside the 10 mm requirement
            # Diameter: enclosing circle of the back-projected outline; the sharp leaf tip is narrower than a
            # pixel of the scene camera (footprint ~1.5 mm), hence a tolerance of a few footprints.
            assert abs(det.diameter - leaf.diameter) < max(0.05 * leaf.diameter, 3 * det.footprint * seg.scale)


def test_detection_rejects_mismatched_camera():
    img = np.zeros((100, 100, 3), np.uint8)
    with pytest.raises(InvalidInputError):
        detect_crops(img, CAM, T_BC, H)
