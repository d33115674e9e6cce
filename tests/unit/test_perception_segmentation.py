"""Leaf segmentation (spray_perception.segmentation) on rendered images: ExG + Otsu with the no-leaf guard,
morphology, connected components, reduced resolution and ROI."""

import numpy as np
import pytest

from spray_core.errors import InvalidInputError
from spray_core.scene import Leaf, leaf_outline
from spray_perception import synthetic as syn
from spray_perception.segmentation import SegmentationConfig, excess_green, segment

CAM = syn.hand_camera()
POSE = syn.down_looking_pose(0.0, 0.0, 0.35)


def _leaf(x=0.0, y=0.0, d=0.06, seed=1, yaw=0.4):
    return Leaf(leaf_outline(d, np.random.default_rng(seed)), np.array([x, y, 0.0]), yaw=yaw)


def test_excess_green_values():
    img = np.array([[[40, 150, 40], [120, 86, 58], [255, 255, 255], [0, 255, 0]]], np.uint8)
    exg = excess_green(img)
    assert exg.dtype == np.uint8
    # (2G - R - B)/2 saturated at 0: green 110, brown soil negative -> 0, white 0, pure green 255.
    np.testing.assert_allclose(exg[0].astype(int), [110, 0, 0, 255], atol=1)


def test_leaf_silhouette_matches_truth_mask():
    leaf = _leaf()
    img = syn.render_rgb(CAM, POSE, [leaf], np.random.default_rng(3), noise_sigma=4.0, blur_sigma=0.8)
    seg = segment(img)
    assert len(seg.blobs) == 1
    # Truth: the pixels more than half covered by the leaf.
    cov = syn.coverage(CAM, POSE, leaf.world_polygon())
    truth = cov >= 0.5
    got = seg.labels > 0
    # Same silhouette up to some boundary pixels: the symmetric difference is a fraction of the boundary ring
    # (the pixels the outline crosses, partly covered).
    perimeter = np.count_nonzero((cov > 0.0) & (cov < 1.0))
    diff = np.count_nonzero(got ^ truth)
    print("symmetric difference", diff, "px; boundary ring", perimeter, "px")
    assert diff < 0.5 * perimeter
    assert abs(seg.blobs[0].area - truth.sum()) < 0.01 * truth.sum()
    assert not seg.blobs[0].touches_border


@pytest.mark.parametrize("noise", [0.0, 6.0, 15.0])
def test_pure_soil_gives_no_blob(noise):
    """Otsu alone would split the soil's noise in two: the absolute floor and the contrast rule prevent it."""
    img = syn.render_rgb(CAM, POSE, [], np.random.default_rng(5), noise_sigma=noise, blur_sigma=0.5)
    seg = segment(img)
    assert seg.blobs == []
    assert np.count_nonzero(seg.mask) == 0
    # Without the guard, plain Otsu would declare a large share of the soil as leaf.
    unguarded = segment(
        img,
        SegmentationConfig(min_threshold=0.0, min_contrast=0.0, min_area=0.0, open_kernel=0, close_kernel=0),
    )
    if noise > 0:
        assert np.count_nonzero(unguarded.mask) > 1000


def test_uniform_images_give_no_blob():
    for value in (0, 128, 255):
        img = np.full((60, 80, 3), value, np.uint8)
        assert segment(img).blobs == []


def test_two_leaves_two_blobs_and_small_noise_removed():
    leaves = [_leaf(-0.05, 0.0, seed=2), _leaf(0.06, 0.02, d=0.04, seed=3)]
    img = syn.render_rgb(CAM, POSE, leaves, np.random.default_rng(4), noise_sigma=5.0)
    # A few green speckles (single pixels) that opening and min_area must remove.
    rng = np.random.default_rng(9)
    for _ in range(30):
        u, v = rng.integers(0, 640), rng.integers(0, 480)
        img[v, u] = (40, 160, 40)
    seg = segment(img)
    assert len(seg.blobs) == 2


def test_border_flag():
    leaf = _leaf(x=0.125, y=0.0)  # the image's right edge is at x = 0.35 * tan(31°) = 0.21 m; leaf at the edge
    u_edge = CAM.project(np.array([[0.21, 0.0, 0.35]]))[0, 0]
    assert u_edge > 639
    leaf_edge = _leaf(x=0.20, y=0.0)
    img = syn.render_rgb(CAM, POSE, [leaf, leaf_edge], np.random.default_rng(1))
    seg = segment(img)
    flags = sorted((b.centroid[0], b.touches_border) for b in seg.blobs)
    assert [f for _, f in flags] == [False, True]


def test_reduced_resolution_keeps_the_centroid():
    leaf = _leaf(0.02, -0.01)
    img = syn.render_rgb(CAM, POSE, [leaf], np.random.default_rng(6), noise_sigma=3.0)
    full = segment(img).blobs[0]
    half = segment(img, SegmentationConfig(scale=2)).blobs[0]
    assert np.hypot(*(np.subtract(full.centroid, half.centroid))) < 0.5
    assert abs(half.area / full.area - 1.0) < 0.03


def test_roi_gives_full_image_coordinates():
    leaf = _leaf(0.03, 0.02)
    img = syn.render_rgb(CAM, POSE, [leaf], np.random.default_rng(7))
    full = segment(img).blobs[0]
    x, y = full.centroid
    roi = segment(img, roi=(int(x) - 80, int(y) - 80, 160, 160)).blobs[0]
    np.testing.assert_allclose(roi.centroid, full.centroid, atol=1e-9)
    assert not roi.touches_roi
    clipped = segment(img, roi=(int(x), int(y) - 80, 200, 160)).blobs[0]
    assert clipped.touches_roi and not clipped.touches_border


def test_bad_input_raises():
    with pytest.raises(InvalidInputError):
        segment(np.zeros((10, 10), np.uint8))
    with pytest.raises(InvalidInputError):
        segment(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(InvalidInputError):
        segment(np.zeros((0, 10, 3), np.uint8))
    with pytest.raises(InvalidInputError):
        segment(np.zeros((10, 10, 3), np.uint8), roi=(50, 50, 10, 10))
    with pytest.raises(InvalidInputError):
        SegmentationConfig(scale=0)
