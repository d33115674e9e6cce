"""Scene-camera crop localization and platform-speed estimation (spray_perception.crop_localization) on
rendered scene images, against the leaves' true positions and the platform's true speed."""

from collections import deque

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.scene import Leaf, leaf_outline
from spray_perception import synthetic as syn
from spray_perception.crop_localization import (
    CropLocalizer,
    CropTrack,
    CropTrackerConfig,
    VelocityFitConfig,
    detect_crops,
    fit_platform_velocity,
    intersect_plane,
)
from spray_perception.segmentation import SegmentationConfig

CAM = syn.scene_camera()
T_BC = syn.scene_camera_extrinsics(height=0.7, forward=0.05, pitch_down=np.deg2rad(45.0))
H = 0.10  # canopy height
SEG = SegmentationConfig(scale=2, min_area=80.0)
# The synthetic renderer's soil is painted in image space (it does not move with the platform), so these tests use
# the crop tracks' velocity fit; the ground odometry and the parallax heights are tested on the simulator's
# frames (test_perception_sim_renderer.py).
TRACKS_ONLY = CropTrackerConfig(velocity=VelocityFitConfig(from_ground=False))


def _row(rng, xs, diam=(0.03, 0.06)):
    return [
        Leaf(
            leaf_outline(rng.uniform(*diam), rng),
            np.array([x, rng.uniform(-0.04, 0.04), H]),
            yaw=rng.uniform(0, 2 * np.pi),
        )
        for x in xs
    ]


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
    leaves = _row(rng, [0.55, 0.95, 1.4])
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
            assert abs(det.diameter - leaf.diameter) < max(
                0.05 * leaf.diameter, 3 * det.footprint * seg.scale
            )


def test_full_resolution_outline_refinement():
    """Half-resolution segmentation loses thin leaf tips; re-segmenting each blob's box at full resolution
    gives
    the full-resolution outline back, and CropLocalizer passes the choice on."""
    rng = np.random.default_rng(11)
    leaves = _row(rng, [0.6, 1.0, 1.5], diam=(0.05, 0.06))
    img = syn.render_rgb(CAM, T_BC, leaves, rng, noise_sigma=3.0)
    full, _ = detect_crops(img, CAM, T_BC, H, SegmentationConfig(min_area=80.0))
    refined, _ = detect_crops(img, CAM, T_BC, H, SEG, refine_full_resolution=True)
    coarse, _ = detect_crops(img, CAM, T_BC, H, SEG, refine_full_resolution=False)
    key = lambda d: d.position[0]  # noqa: E731
    full, refined, coarse = (sorted(x, key=key) for x in (full, refined, coarse))
    d_full = np.array([d.diameter for d in full])
    d_ref = np.array([d.diameter for d in refined])
    d_coarse = np.array([d.diameter for d in coarse])
    np.testing.assert_allclose(d_ref, d_full, rtol=0.01)
    assert np.abs(d_ref - d_full).sum() < np.abs(d_coarse - d_full).sum()
    for refine, expected in ((True, d_ref), (False, d_coarse)):
        res = CropLocalizer(CAM, T_BC, H, SEG, TRACKS_ONLY, refine_full_resolution=refine).process(img, 0.0)
        np.testing.assert_allclose(sorted(d.diameter for d in res.detections), np.sort(expected))


def test_detection_rejects_mismatched_camera():
    img = np.zeros((100, 100, 3), np.uint8)
    with pytest.raises(InvalidInputError):
        detect_crops(img, CAM, T_BC, H)


def _drive(localizer, leaves, speeds, fps=10.0, noise=4.0, seed=0, t0=0.0):
    """Drive along +x with speed(t); yields (t, x_platform, v_true, result)."""
    rng = np.random.default_rng(seed)
    x = 0.0
    dt = 1.0 / fps
    k = 0
    while True:
        t = t0 + k * dt
        v = speeds(t)
        if v is None:
            return
        world_from_base = tf.make_transform(None, (x, 0.0, 0.0))
        img = syn.render_rgb(CAM, world_from_base @ T_BC, leaves, rng, noise_sigma=noise)
        yield t, x, v, localizer.process(img, t)
        x += v * dt
        k += 1


def test_tracking_ids_are_stable_and_positions_accurate():
    rng = np.random.default_rng(2)
    leaves = _row(rng, [0.7, 1.2, 1.7])
    loc = CropLocalizer(CAM, T_BC, H, SEG, TRACKS_ONLY)
    first_ids = None
    for t, x, _, res in _drive(loc, leaves, lambda t: 0.2 if t < 1.5 else None):
        seen = [c for c in res.crops if c.last_seen == t]
        for c in seen:
            truth = [lf.position - [x, 0, 0] for lf in leaves]
            assert min(np.linalg.norm(c.position - p) for p in truth) < 0.010
        if t >= 0.1 and first_ids is None:
            first_ids = {
                c.track_id: int(np.argmin([abs(lf.position[0] - x - c.position[0]) for lf in leaves]))
                for c in seen
            }
        if first_ids:
            for c in seen:
                if c.track_id in first_ids:
                    j = first_ids[c.track_id]
                    assert np.linalg.norm(c.position[:2] - (leaves[j].position[:2] - [x, 0])) < 0.010
    assert first_ids and len(first_ids) == 3
    assert len({c.track_id for c in loc.tracks}) == len(loc.tracks)
    assert {tr.track_id for tr in loc.tracks} >= set(first_ids)  # nobody lost an id


def test_speed_constant_and_step_reconverge_within_1s():
    rng = np.random.default_rng(3)
    leaves = _row(rng, np.arange(0.55, 3.2, 0.45))
    loc = CropLocalizer(CAM, T_BC, H, SEG, TRACKS_ONLY)
    t_step = 1.5

    def speed(t):
        if t > 3.05:
            return None
        return 0.12 if t < t_step else 0.28

    log = []
    for t, _, v, res in _drive(loc, leaves, speed, seed=4):
        log.append((t, v, res.velocity.velocity.copy(), res.velocity.valid))
    for t, v, est, valid in log:
        if 0.6 <= t < t_step:  # constant speed: converged
            assert valid and abs(est[0] / v - 1.0) < 0.03, (t, est)
            assert abs(est[1]) < 0.003
        if t >= t_step + 1.0:  # one second after the step
            assert valid and abs(est[0] / v - 1.0) < 0.03, (t, est)
            assert abs(est[1]) < 0.003


def test_velocity_fit_rejects_a_jolt_outlier():
    cfg = CropTrackerConfig()
    tracks = []
    for i in range(3):
        tr = CropTrack(i, np.zeros(3), 0.0, 0.0, 1, 0.001, 0.001)
        tr.history = deque((t, 1.0 + 0.5 * i - 0.2 * t, 0.01 * i) for t in np.arange(0.0, 0.55, 0.1))
        tracks.append(tr)
    # A jolt displaces every crop by 3 cm in one frame.
    t_j = 0.3
    for tr in tracks:
        tr.history = type(tr.history)(
            (t, x + (0.03 if abs(t - t_j) < 1e-9 else 0.0), y) for t, x, y in tr.history
        )
    est = fit_platform_velocity(tracks, 0.5, cfg)
    assert est is not None and est.valid
    assert est.velocity[0] == pytest.approx(0.2, rel=1e-6)
    assert abs(est.velocity[1]) < 1e-9


def test_time_going_backwards_resets_and_no_crops_hold_the_estimate():
    rng = np.random.default_rng(5)
    leaves = _row(rng, [0.7, 1.1])
    loc = CropLocalizer(CAM, T_BC, H, SEG, TRACKS_ONLY)
    res = None
    for step in _drive(loc, leaves, lambda t: 0.15 if t < 0.75 else None):
        res = step[3]
    assert res.velocity.valid and res.velocity.velocity[0] == pytest.approx(0.15, rel=0.03)
    empty = syn.render_rgb(CAM, T_BC, [], rng)
    r = loc.process(empty, 0.9)
    assert r.velocity.velocity[0] == pytest.approx(0.15, rel=0.03)  # held, tracks coasting
    assert all(c.last_seen < 0.9 for c in r.crops)
    r = loc.process(empty, 3.0)  # beyond coast_time: tracks gone, estimate held but marked invalid
    assert r.crops == [] and not r.velocity.valid
    r = loc.process(empty, 0.0)  # time went backwards (sim reset): state cleared
    assert loc.tracks == [] and r.velocity.velocity[0] == 0.0
