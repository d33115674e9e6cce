"""Scene-camera crop localization and platform-speed estimation (spray_perception.crop_localization: detection,
tracking, platform velocity and parallax together) on rendered scene images, against the leaves' true positions
and the platform's true speed. The detection alone: test_perception_crop_detection.py; the velocity fit alone:
test_perception_platform_velocity.py."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_perception import synthetic as syn
from spray_perception.crop_detection import detect_crops
from spray_perception.crop_localization import CropLocalizer, CropTrackerConfig
from spray_perception.platform_velocity import VelocityFitConfig
from spray_perception.segmentation import SegmentationConfig

CAM = syn.scene_camera()
T_BC = syn.scene_camera_extrinsics(height=0.7, forward=0.05, pitch_down=np.deg2rad(45.0))
H = 0.10  # canopy height
SEG = SegmentationConfig(scale=2, min_area=80.0)
# The synthetic renderer's soil is painted in image space (it does not move with the platform), so these tests use
# the crop tracks' velocity fit; the ground odometry and the parallax heights are tested on the simulator's
# frames (test_perception_sim_renderer.py).
TRACKS_ONLY = CropTrackerConfig(velocity=VelocityFitConfig(from_ground=False))


def test_full_resolution_outline_refinement():
    """Half-resolution segmentation loses thin leaf tips; re-segmenting each blob's box at full resolution
    gives
    the full-resolution outline back, and CropLocalizer passes the choice on."""
    rng = np.random.default_rng(11)
    leaves = syn.leaf_row(rng, [0.6, 1.0, 1.5], H, diameter=(0.05, 0.06))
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
    leaves = syn.leaf_row(rng, [0.7, 1.2, 1.7], H)
    loc = CropLocalizer(CAM, T_BC, H, SEG, TRACKS_ONLY)
    first_ids = None
    for t, x, _, res in _drive(loc, leaves, lambda t: 0.2 if t < 1.5 else None):
        seen = [c for c in res.crops if c.last_seen == t]
        for c in seen:
            truth = [lf.position - [x, 0, 0] for lf in leaves]
            assert min(np.linalg.norm(c.position - p) for p in truth) < 0.010
        if t >= 0.1 and first_ids is None:
            first_ids = {
                c.track_id: int(np.argmin([abs(lf.position[0] - x - c.position[0]) for lf in leaves])) for c in seen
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
    leaves = syn.leaf_row(rng, np.arange(0.55, 3.2, 0.45), H)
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


def test_time_going_backwards_resets_and_no_crops_hold_the_estimate():
    rng = np.random.default_rng(5)
    leaves = syn.leaf_row(rng, [0.7, 1.1], H)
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
