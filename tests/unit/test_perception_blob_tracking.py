"""Moment extractor logic (spray_perception.blob_tracking): feature accuracy against the exact projected
moments (spray_core.scene.projected_moments), blob continuity, border flag, no-target status, ROI mode."""

import numpy as np
import pytest

from spray_core.features import STATUS_NO_TARGET, STATUS_OK, STATUS_TOUCHES_BORDER
from spray_core.moments import features_from_moments, moments_from_mask, polygon_moments
from spray_core.scene import Leaf, leaf_outline, projected_moments
from spray_perception import synthetic as syn
from spray_perception.blob_tracking import TargetTracker, blob_moments, shift_moments
from spray_perception.segmentation import SegmentationConfig, segment

CAM = syn.hand_camera()


def _leaf(x, y, d=0.05, seed=0, yaw=0.0, roll=0.0, pitch=0.0):
    return Leaf(leaf_outline(d, np.random.default_rng(seed)), np.array([x, y, 0.0]), yaw=yaw, roll=roll, pitch=pitch)


def _truth(pose, leaf):
    return features_from_moments(projected_moments(CAM, pose, leaf.world_polygon()))


def _errors(f, t):
    return np.hypot(f.xg - t.xg, f.yg - t.yg), abs(f.size / t.size - 1.0)


@pytest.mark.parametrize("seed", range(6))
def test_features_clean_image_within_1px_and_2pct(seed):
    rng = np.random.default_rng(100 + seed)
    leaf = _leaf(
        rng.uniform(-0.04, 0.04),
        rng.uniform(-0.03, 0.03),
        d=rng.uniform(0.03, 0.06),
        seed=seed,
        yaw=rng.uniform(0, 6.28),
        roll=rng.uniform(-0.17, 0.17),
        pitch=rng.uniform(-0.17, 0.17),
    )
    pose = syn.down_looking_pose(0.0, 0.0, rng.uniform(0.2, 0.4))
    img = syn.render_rgb(CAM, pose, [leaf], rng)
    r = TargetTracker().process(img)
    assert r.status == STATUS_OK
    e_c, e_s = _errors(r.features, _truth(pose, leaf))
    assert e_c < 1.0 and e_s < 0.02, (e_c, e_s)


@pytest.mark.parametrize("seed", range(6))
def test_features_noise_and_blur_within_2px_and_2pct(seed):
    rng = np.random.default_rng(200 + seed)
    leaf = _leaf(
        rng.uniform(-0.04, 0.04),
        rng.uniform(-0.03, 0.03),
        d=rng.uniform(0.03, 0.06),
        seed=seed,
        yaw=rng.uniform(0, 6.28),
        roll=rng.uniform(-0.17, 0.17),
    )
    pose = syn.down_looking_pose(0.0, 0.0, rng.uniform(0.2, 0.4))
    img = syn.render_rgb(CAM, pose, [leaf], rng, noise_sigma=10.0, blur_sigma=1.5)
    r = TargetTracker().process(img)
    assert r.status == STATUS_OK
    t = _truth(pose, leaf)
    e_c, e_s = _errors(r.features, t)
    assert e_c < 2.0 and e_s < 0.02, (e_c, e_s)
    # The second moments behind the interaction matrix agree too. mu20 + mu02 = m00·spread carries the area
    # error as well as the size's (≈ 2 % each under this blur), hence the wider bound.
    tm = projected_moments(CAM, pose, leaf.world_polygon())
    assert abs(r.moments.mu20 + r.moments.mu02) == pytest.approx(tm.mu20 + tm.mu02, rel=0.06)
    assert r.features.orientation == pytest.approx(t.orientation, abs=0.05)


def test_shift_moments_matches_direct_computation():
    rng = np.random.default_rng(1)
    mask = np.zeros((50, 70), np.uint8)
    mask[10:30, 20:45] = 1
    mask[rng.integers(5, 50, 40), rng.integers(12, 70, 40)] = 1
    full = moments_from_mask(mask)
    sub = moments_from_mask(mask[5:, 12:])
    shifted = shift_moments(sub, 12, 5)
    for p in range(4):
        for q in range(4 - p):
            assert shifted.raw(p, q) == pytest.approx(full.raw(p, q), rel=1e-9)


def test_reduced_resolution_moments_are_in_full_image_pixels():
    poly = np.array([[100.3, 120.2], [260.7, 140.1], [230.2, 300.8], [90.5, 260.4]])
    img = np.full((480, 640, 3), (110, 85, 60), np.uint8)
    from spray_core.scene import fill_polygons

    fill_polygons(img, [poly], (40, 150, 40))
    t = features_from_moments(polygon_moments(poly))
    for scale in (1, 2):
        seg = segment(img, SegmentationConfig(scale=scale, open_kernel=0, close_kernel=0))
        f = features_from_moments(blob_moments(seg, seg.blobs[0]))
        assert np.hypot(f.xg - t.xg, f.yg - t.yg) < 0.6
        assert f.size == pytest.approx(t.size, rel=0.02)


def test_continuity_tracked_leaf_keeps_its_id_when_a_bigger_one_appears():
    """Leaf A is tracked; a bigger, more central leaf B enters the view: A keeps its id, B is not picked."""
    a = _leaf(0.05, 0.02, d=0.04, seed=3)
    b = _leaf(0.0, 0.0, d=0.06, seed=4)
    tracker = TargetTracker()
    rng = np.random.default_rng(5)
    ids = []
    for k in range(12):
        # The camera moves: A drifts across the image; B is visible from frame 4 on.
        pose = syn.down_looking_pose(0.004 * k, 0.0, 0.3)
        leaves = [a] + ([b] if k >= 4 else [])
        img = syn.render_rgb(CAM, pose, leaves, rng, noise_sigma=4.0)
        r = tracker.process(img)
        assert r.status == STATUS_OK
        ids.append(r.blob_id)
        t = _truth(pose, a)
        assert np.hypot(r.features.xg - t.xg, r.features.yg - t.yg) < 1.0, f"frame {k} tracked the wrong leaf"
        if k >= 4:
            assert r.n_blobs == 2
    assert len(set(ids)) == 1
    # A fresh tracker acquires the bigger, central leaf B instead.
    r = TargetTracker().process(img)
    tb = _truth(pose, b)
    assert np.hypot(r.features.xg - tb.xg, r.features.yg - tb.yg) < 1.0


def test_target_lost_then_reacquired_with_a_new_id():
    a = _leaf(0.0, 0.0, seed=6)
    pose = syn.down_looking_pose(0.0, 0.0, 0.3)
    rng = np.random.default_rng(7)
    tracker = TargetTracker()
    with_leaf = syn.render_rgb(CAM, pose, [a], rng)
    soil = syn.render_rgb(CAM, pose, [], rng)
    r1 = tracker.process(with_leaf)
    assert r1.status == STATUS_OK and r1.blob_id > 0
    r2 = tracker.process(soil)
    assert r2.status == STATUS_NO_TARGET and r2.blob_id == 0 and r2.features is None
    # Back after one missed frame: same blob, same id.
    assert tracker.process(with_leaf).blob_id == r1.blob_id
    for _ in range(tracker.config.max_missed + 1):
        assert tracker.process(soil).status == STATUS_NO_TARGET
    r3 = tracker.process(with_leaf)
    assert r3.status == STATUS_OK and r3.blob_id != r1.blob_id


def test_border_flag_and_status():
    pose = syn.down_looking_pose(0.0, 0.0, 0.3)
    # Image half-width at 0.3 m: 0.3 * tan(31°) = 0.18 m. A leaf centred at 0.17 m sticks out.
    leaf = _leaf(0.17, 0.0, d=0.05, seed=8)
    img = syn.render_rgb(CAM, pose, [leaf], np.random.default_rng(9))
    r = TargetTracker().process(img)
    assert r.status == STATUS_TOUCHES_BORDER
    assert r.blob.touches_border
    # Inside with a margin: OK.
    inside = _leaf(0.10, 0.0, d=0.05, seed=8)
    r = TargetTracker().process(syn.render_rgb(CAM, pose, [inside], np.random.default_rng(9)))
    assert r.status == STATUS_OK


def test_no_leaf_no_target():
    pose = syn.down_looking_pose(0.0, 0.0, 0.3)
    r = TargetTracker().process(syn.render_rgb(CAM, pose, [], np.random.default_rng(10), noise_sigma=8.0))
    assert r.status == STATUS_NO_TARGET and r.features is None and r.n_blobs == 0


def test_roi_mode_gives_the_same_features_as_full_frame():
    a = _leaf(0.01, -0.01, seed=11)
    other = _leaf(-0.12, 0.08, d=0.03, seed=12)
    rng = np.random.default_rng(13)
    full, roi = TargetTracker(), TargetTracker(use_roi=True)
    used = []
    for k in range(6):
        pose = syn.down_looking_pose(0.003 * k, 0.002 * k, 0.3)
        img = syn.render_rgb(CAM, pose, [a, other], rng, noise_sigma=5.0)
        rf, rr = full.process(img), roi.process(img)
        used.append(rr.used_roi)
        assert rr.blob_id == roi.current_id
        assert rf.features.xg == pytest.approx(rr.features.xg, abs=0.05)
        assert rf.features.yg == pytest.approx(rr.features.yg, abs=0.05)
        assert rf.features.size == pytest.approx(rr.features.size, rel=0.005)
    assert used[0] is False and all(used[1:])


def test_roi_mode_at_the_image_border_matches_full_frame():
    """The target drifts out over the right edge: the ROI's own sides never cut it (full-frame fallback)."""
    a = _leaf(0.12, 0.0, d=0.05, seed=14)
    rng = np.random.default_rng(15)
    full, roi = TargetTracker(), TargetTracker(use_roi=True)
    statuses = []
    for k in range(8):
        pose = syn.down_looking_pose(-0.008 * k, 0.0, 0.3)
        img = syn.render_rgb(CAM, pose, [a], rng, noise_sigma=3.0)
        rf, rr = full.process(img), roi.process(img)
        statuses.append(rr.status)
        assert rr.status == rf.status and rr.blob_id == roi.current_id
        # (The ROI's own threshold may differ slightly from the full frame's: a pixel or two of area.)
        assert rr.features.area == pytest.approx(rf.features.area, rel=0.005)
        assert rr.features.xg == pytest.approx(rf.features.xg, abs=0.05)
    assert statuses[0] == STATUS_OK and statuses[-1] == STATUS_TOUCHES_BORDER


@pytest.mark.parametrize("use_roi", [False, True])
def test_leaf_sweeping_in_over_the_border_is_tracked_in_every_frame(use_roi):
    """A leaf comes into view fast (~40 px per frame, as at 0.275 m/s 0.13 m above it): its visible part grows by
    more than max_area_ratio per frame while it crosses the border. Once seen it is tracked in every frame, under
    one id (found in the closed loop: three frames without features right after the first sight, then a new id)."""
    leaf = _leaf(0.205, 0.0, d=0.05, seed=16)
    rng = np.random.default_rng(17)
    tracker = TargetTracker(use_roi=use_roi)
    seen = []
    for k in range(9):
        pose = syn.down_looking_pose(0.012 * k, 0.0, 0.3)
        r = tracker.process(syn.render_rgb(CAM, pose, [leaf], rng, noise_sigma=3.0))
        if seen or r.status != STATUS_NO_TARGET:
            seen.append((r.status, r.blob_id))
    statuses = [s for s, _ in seen]
    assert len(seen) >= 6 and STATUS_NO_TARGET not in statuses, seen
    assert statuses[0] == STATUS_TOUCHES_BORDER and statuses[-1] == STATUS_OK
    assert len({i for _, i in seen}) == 1, seen
