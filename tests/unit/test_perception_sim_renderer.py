"""The perception core on the simulator's own rendered frames (spray_sim.simulation, no ROS), against its
ground truth: leaf positions in base_link, platform speed, and the exact projected features of the hand
camera."""

import numpy as np
import pytest

from spray_core import transforms as tf

simulation = pytest.importorskip("spray_sim.simulation", reason="spray_sim's simulation core is not available")
scenario = pytest.importorskip("spray_sim.scenario", reason="spray_sim's scenario loader is not available")

from spray_core.features import STATUS_OK  # noqa: E402
from spray_perception.blob_tracking import TargetTracker  # noqa: E402
from spray_perception.crop_localization import CropLocalizer  # noqa: E402
from spray_perception.segmentation import SegmentationConfig  # noqa: E402

CANOPY = 0.10


def _sim(overrides, **config):
    sc = scenario.load_scenario(None, seed=3, overrides=overrides)
    return sc, simulation.Simulation(sc, simulation.SimConfig(**config))


def test_scene_localization_and_speed_step_on_sim_frames():
    """Flat leaves on the canopy plane, no jolts, a speed step 0.12 -> 0.28 m/s at t = 1.5 s."""
    sc, sim = _sim(
        {
            "row": {"canopy_height": [CANOPY, CANOPY], "num_leaves": 6, "first_leaf_x": 0.8, "max_tilt": 0.0},
            "platform": {
                "jolts": {"enabled": False},
                "speed_profile": {"type": "steps", "knots": [[0.0, 0.12], [1.5, 0.28]]},
            },
        },
        render_hand=False,
    )
    loc = CropLocalizer(sc.scene.camera, sc.scene.base_from_camera, CANOPY, SegmentationConfig(scale=2, min_area=80))
    checked_pos, checked_speed, diam_err = 0, 0, []
    while sim.t < 3.0:
        _, events = sim.advance()
        if "scene" not in events:
            continue
        res = loc.process(sim.render("scene"), sim.t)
        base_from_world = tf.invert(sim.world_from_base())
        truth = [(tf.apply(base_from_world, lf.leaf.position), lf.diameter) for lf in sim.leaves]
        for c in res.crops:
            if c.last_seen != sim.t:
                continue
            p, d = min(truth, key=lambda pd: np.linalg.norm(pd[0] - c.position))
            assert np.linalg.norm(c.position - p) < 0.010, (sim.t, c.position, p)
            diam_err.append(abs(c.diameter - d) / d)
            checked_pos += 1
        v_true = sim.platform_twist()[0][0]
        if 0.6 <= sim.t < 1.5 or sim.t >= 2.5:
            assert res.velocity.valid
            assert abs(res.velocity.velocity[0] / v_true - 1.0) < 0.03, (sim.t, res.velocity.velocity, v_true)
            checked_speed += 1
    assert checked_pos > 30 and checked_speed >= 14
    print(
        "scene: crops checked",
        checked_pos,
        "speed checks",
        checked_speed,
        "median diameter error",
        np.median(diam_err),
    )
    assert np.median(diam_err) < 0.05


def test_hand_features_on_sim_frames():
    """Leaves pass under the eye-in-hand camera (arm at its initial pose): features of every fully visible
    leaf
    within 2 px (centroid) and 2 % (size) of the exact projected moments, with the sim's noise and blur."""
    sc, sim = _sim(
        {
            "row": {"num_leaves": 2, "first_leaf_x": 0.30},
            "platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.15}},
        },
        publish_scene_camera=False,
    )
    tracker = TargetTracker(use_roi=True)
    checked = []
    while sim.t < 2.0 and len(checked) < 12:
        _, events = sim.advance()
        if "hand" not in events:
            continue
        truth = sim.hand_features_truth()
        if len(truth) != 1 or not truth[0].fully_visible:
            tracker.reset()
            continue
        r = tracker.process(sim.render("hand"))
        t = truth[0].features
        if r.status != STATUS_OK:
            continue  # e.g. the leaf is fully inside, but within a pixel of the border
        e_c = np.hypot(r.features.xg - t.xg, r.features.yg - t.yg)
        e_s = abs(r.features.size / t.size - 1.0)
        checked.append((e_c, e_s))
        assert e_c < 2.0 and e_s < 0.02, (sim.t, e_c, e_s, t)
    print(
        "hand frames checked:",
        len(checked),
        "max centroid error px",
        max(c for c, _ in checked),
        "max size error",
        max(s for _, s in checked),
    )
    assert len(checked) >= 5, f"only {len(checked)} frames with a fully visible leaf"


def _drive_scene(loc, sim, t_end, odometry=None):
    """Process the simulator's scene frames until t_end; yields (result, base_from_world) per frame."""
    while sim.t < t_end:
        _, events = sim.advance()
        if "scene" not in events:
            continue
        image = sim.render("scene")
        if odometry is not None:
            odometry.process(image, sim.t)
        yield (None if loc is None else loc.process(image, sim.t)), tf.invert(sim.world_from_base())


def test_ground_odometry_against_the_platform_truth_with_jolts():
    """Travel and velocity from the soil's motion (default scenario: jolts of up to 8 mm and 2 deg, speed ramp
    to 0.275 m/s): after 1.5 m of travel the summed displacement is within 5 mm, the velocity within 2 %."""
    from spray_perception.ground_flow import GroundOdometry

    sc, sim = _sim(
        {
            "row": {"num_leaves": 4},
            "platform": {"speed_profile": {"type": "ramps", "knots": [[0.0, 0.0], [1.0, 0.275]]}},
        },
        render_hand=False,
    )
    odo = GroundOdometry(sc.scene.camera, sc.scene.base_from_camera)
    start, speed_errors = sim.world_from_base()[:2, 3].copy(), []
    for _, _ in _drive_scene(None, sim, 6.0, odo):
        v_true = sim.platform_twist()[0][0]
        if sim.t > 1.5 and odo.velocity is not None:
            speed_errors.append(abs(odo.velocity[0] / v_true - 1.0))
    travelled = sim.world_from_base()[:2, 3] - start
    print(
        f"travel {travelled} m, odometry error {1000 * (odo.travel - travelled)} mm, "
        f"max speed error {max(speed_errors):.4f}"
    )
    assert travelled[0] > 1.3
    assert np.linalg.norm(odo.travel - travelled) < 0.005
    assert max(speed_errors) < 0.02 and len(speed_errors) > 30


def test_crop_heights_from_parallax_against_truth():
    """Leaves at 0.05-0.20 m (the default scenario, with jolts) seen against a canopy plane at 0.125 m: on the
    plane alone a leaf's position is off by up to ~4 cm along the row and 7.5 cm in height (and more far ahead);
    with the parallax (after 0.15 m of travel over the track) 95 % of the estimates are within 12 mm in x and
    15 mm in z, on average within 5 mm, a fifth of the plane's error at most. Both estimates come from the same
    frames (two localizers). Seen: means 1.9 / 1.7 mm against 52 / 35 mm; the worst, 37 mm, is a track whose
    last detection was cut short (not asserted)."""
    from spray_perception.crop_localization import CropTrackerConfig
    from spray_perception.platform_velocity import VelocityFitConfig

    sc, sim = _sim(
        {
            "row": {"num_leaves": 8, "first_leaf_x": 0.9},
            "platform": {"speed_profile": {"type": "ramps", "knots": [[0.0, 0.0], [1.0, 0.275]]}},
        },
        render_hand=False,
    )
    seg = SegmentationConfig(scale=2, min_area=80)
    parallax = CropLocalizer(sc.scene.camera, sc.scene.base_from_camera, 0.125, seg)
    plane = CropLocalizer(
        sc.scene.camera,
        sc.scene.base_from_camera,
        0.125,
        seg,
        CropTrackerConfig(velocity=VelocityFitConfig(from_ground=False)),
    )
    err_parallax, err_plane = [], []
    while sim.t < 6.0:
        _, events = sim.advance()
        if "scene" not in events:
            continue
        image = sim.render("scene")
        res, res_plane = parallax.process(image, sim.t), plane.process(image, sim.t)
        base_from_world = tf.invert(sim.world_from_base())
        truth = [tf.apply(base_from_world, lf.leaf.position) for lf in sim.leaves]
        for c in res.crops:
            tr = next(t for t in parallax.tracks if t.track_id == c.track_id)
            travel = np.ptp([o[3] for o in tr.history])
            if c.last_seen != sim.t or travel < 0.15:
                continue
            p = min(truth, key=lambda q: np.linalg.norm(q[:2] - c.position[:2]))
            err_parallax.append(np.abs(c.position - p)[[0, 2]])
        for c in res_plane.crops:
            if c.last_seen == sim.t:
                p = min(truth, key=lambda q: np.linalg.norm(q[:2] - c.position[:2]))
                err_plane.append(np.abs(c.position - p)[[0, 2]])
    e, e0 = np.array(err_parallax), np.array(err_plane)
    print(
        f"parallax: {len(e)} estimates, max |dx| {e[:, 0].max():.4f} m, max |dz| {e[:, 1].max():.4f} m, "
        f"mean {e.mean(axis=0)}; plane: max {e0.max(axis=0)}, mean {e0.mean(axis=0)}"
    )
    assert len(e) > 40
    p95 = np.percentile(e, 95, axis=0)
    assert p95[0] < 0.012 and p95[1] < 0.015, p95
    assert np.all(e.mean(axis=0) < 0.005)
    assert e0[:, 1].max() > 0.05  # the test has leaves well off the plane
    assert np.all(e.mean(axis=0) < 0.2 * e0.mean(axis=0))
