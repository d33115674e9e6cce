"""spray_core.lens: the lens models against the plumb_bob / rational_polynomial formulas written out here, the
directions of the rectifier (raw -> ideal) and of the simulator's distorting map (ideal -> raw) with known points,
and the features of a distorting simulated camera: rectified with its calibrated camera_info they agree with the
ground truth far better than without the correction (hand camera moments, scene camera crop positions).

Run: scripts/run.sh python -m pytest tests/unit/test_lens.py -q
"""

import cv2
import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.features import STATUS_OK
from spray_core.lens import LensModel, Rectifier, distorting_map, padded_camera

simulation = pytest.importorskip("spray_sim.simulation", reason="spray_sim's simulation core is not available")
scenario = pytest.importorskip("spray_sim.scenario", reason="spray_sim's scenario loader is not available")

from spray_perception.blob_tracking import TargetTracker  # noqa: E402
from spray_perception.crop_localization import CropLocalizer  # noqa: E402
from spray_perception.segmentation import SegmentationConfig  # noqa: E402

CAM = PinholeCamera(640, 480, 566.0, 566.0, 319.5, 239.5)
# a wide-angle USB camera's barrel lens (about 30 px at the corners), and a rational one with pincushion
PLUMB_BOB = (-0.28, 0.09, 0.0012, -0.0008, -0.012)
RATIONAL = (0.12, -0.03, 0.0005, 0.0004, 0.002, 0.02, -0.01, 0.001)


def distort_reference(camera: PinholeCamera, d, pixels_ideal) -> np.ndarray:
    """ROS/OpenCV's plumb_bob (5) and rational_polynomial (8) written out: ideal pixels -> raw pixels."""
    d = list(d) + [0.0] * (8 - len(d))
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = camera.normalize(np.asarray(pixels_ideal, float)).T
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=1)


GRID = np.array([[u, v] for u in np.linspace(0, 639, 9) for v in np.linspace(0, 479, 7)])


@pytest.mark.parametrize("model,d", [("plumb_bob", PLUMB_BOB), ("rational_polynomial", RATIONAL)])
def test_distort_matches_the_formula_and_undistort_inverts_it(model, d):
    lens = LensModel(CAM, model, d)
    raw = lens.distort(GRID)
    np.testing.assert_allclose(raw, distort_reference(CAM, d, GRID), atol=1e-9)
    assert np.abs(raw - GRID).max() > 10.0  # a real lens, not a no-op
    np.testing.assert_allclose(lens.undistort(raw), GRID, atol=1e-6)


def test_rectified_camera_and_rotation_are_honoured():
    new = PinholeCamera(640, 480, 500.0, 505.0, 322.0, 236.0)
    R = tf.rot_z(0.01) @ tf.rot_x(-0.005) if hasattr(tf, "rot_z") else cv2.Rodrigues(np.array([-0.005, 0.0, 0.01]))[0]
    lens = LensModel(CAM, "plumb_bob", PLUMB_BOB, tuple(R.reshape(-1)), new)
    ideal = np.array([[100.0, 80.0], [320.0, 240.0], [600.0, 420.0]])
    # the independent path: rectified pixel -> ray in the rectified frame -> R^T -> raw camera's ideal pixel
    rays = np.hstack([new.normalize(ideal), np.ones((3, 1))]) @ R
    raw_ideal = CAM.project(rays)
    np.testing.assert_allclose(lens.distort(ideal), distort_reference(CAM, PLUMB_BOB, raw_ideal), atol=1e-9)
    np.testing.assert_allclose(lens.undistort(lens.distort(ideal)), ideal, atol=1e-6)


def _dot_centre(img) -> np.ndarray:
    m = cv2.moments(img.astype(np.float32))
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


def test_rectifier_moves_a_raw_dot_to_its_ideal_place():
    lens = LensModel(CAM, "plumb_bob", PLUMB_BOB)
    ideal = np.array([560.0, 400.0])  # far off-centre: the lens moves it ~20 px
    raw = distort_reference(CAM, PLUMB_BOB, [ideal])[0]
    img = np.zeros((480, 640), np.uint8)
    cv2.circle(img, tuple(int(round(c * 16)) for c in raw), 4 * 16, 255, -1, cv2.LINE_AA, 4)
    assert np.linalg.norm(_dot_centre(img) - ideal) > 15.0
    out = Rectifier(lens).rectify(img)
    assert np.linalg.norm(_dot_centre(out) - ideal) < 0.3, (_dot_centre(out), ideal)


def test_distorting_map_shows_an_ideal_dot_where_the_lens_puts_it():
    for d in (PLUMB_BOB, RATIONAL):
        lens = LensModel(CAM, "plumb_bob" if len(d) == 5 else "rational_polynomial", d)
        mx, my, pad = distorting_map(lens)
        assert mx.shape == (480, 640) and pad >= 2
        big = padded_camera(CAM, pad)
        ideal = np.array([[60.0, 50.0], [560.0, 400.0], [320.0, 240.0]])  # integer: the dot is drawn on a pixel
        for p in ideal:
            img = np.zeros((big.height, big.width), np.float32)
            cv2.circle(img, (int(p[0]) + pad, int(p[1]) + pad), 4, 1.0, -1)
            out = cv2.remap(img, mx, my, cv2.INTER_LINEAR)
            want = distort_reference(CAM, d, [p])[0]
            assert np.linalg.norm(_dot_centre(out) - want) < 0.3, (d, p, _dot_centre(out), want)


def test_barrel_lens_sees_beyond_the_ideal_image_and_the_pad_covers_it():
    lens = LensModel(CAM, "plumb_bob", PLUMB_BOB)
    mx, my, pad = distorting_map(lens)
    assert mx.min() < pad and mx.min() >= 0 and my.min() >= 0  # inside the padded ideal image
    assert mx.max() <= CAM.width - 1 + 2 * pad and my.max() <= CAM.height - 1 + 2 * pad
    corner = lens.undistort([[0.0, 0.0]])[0]
    assert corner[0] < -20 and corner[1] < -10  # the raw corner sees far outside the ideal image


def test_ideal_lens_is_the_identity_and_bad_lenses_are_refused():
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)
    rect = Rectifier(LensModel(CAM))
    assert rect.rectify(img) is img and rect.camera == CAM
    with pytest.raises(InvalidInputError, match="calibrated for 640x480"):
        Rectifier(LensModel(CAM, "plumb_bob", PLUMB_BOB)).rectify(img[:, :320])
    with pytest.raises(InvalidInputError, match="needs 8 coefficients"):
        LensModel(CAM, "rational_polynomial", PLUMB_BOB)
    with pytest.raises(InvalidInputError, match="unsupported distortion model 'fisheye'"):
        LensModel(CAM, "fisheye", (0.1, 0.0, 0.0, 0.0))
    with pytest.raises(InvalidInputError, match="finite"):
        LensModel(CAM, "plumb_bob", (np.nan, 0, 0, 0, 0))


# The simulator's distorting cameras, seen by the perception cores -----------------------------------------


def _sim(camera: str, d, overrides, **config):
    over = {"cameras": {camera: {"distortion_model": "plumb_bob", "distortion": list(d)}}}
    sc = scenario.load_scenario(None, seed=3, overrides=scenario.merge_scenario(overrides, over))
    return sc, simulation.Simulation(sc, simulation.SimConfig(**config))


def test_hand_features_of_a_distorting_camera_rectified_agree_with_the_truth():
    """Two leaves pass under the hand camera (arm still): the features of each frame with one fully visible leaf,
    from the distorted image rectified with the lens's calibration, against the exact features of the ideal
    pinhole (sim.hand_features_truth); the same tracker on the unrectified images for comparison."""
    row = {"row": {"num_leaves": 2, "first_leaf_x": 0.30}}
    plat = {"platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.15}}}
    sc, sim = _sim("hand", PLUMB_BOB, {**row, **plat}, publish_scene_camera=False)
    assert sc.hand.distorted and sc.hand.lens.camera == sc.hand.camera
    rect = Rectifier(sc.hand.lens)
    fixed, raw = TargetTracker(use_roi=True), TargetTracker(use_roi=True)
    err_fixed, err_raw = [], []
    while sim.t < 2.0:
        _, events = sim.advance()
        if "hand" not in events:
            continue
        truth = sim.hand_features_truth()
        if len(truth) != 1 or not truth[0].fully_visible:
            fixed.reset()
            raw.reset()
            continue
        img = sim.render("hand")
        a, b = fixed.process(rect.rectify(img)), raw.process(img)
        if a.status != STATUS_OK or b.status != STATUS_OK:
            continue
        t = truth[0].features
        for r, errs in ((a, err_fixed), (b, err_raw)):
            errs.append((np.hypot(r.features.xg - t.xg, r.features.yg - t.yg), abs(r.features.size / t.size - 1)))
    assert len(err_fixed) >= 5, f"only {len(err_fixed)} frames with a fully visible leaf"
    c_fixed, s_fixed = np.max(err_fixed, axis=0)
    c_raw, s_raw = np.max(err_raw, axis=0)
    msg = (
        f"{len(err_fixed)} frames: rectified max centroid error {c_fixed:.2f} px, size {s_fixed:.2%}; "
        f"unrectified {c_raw:.2f} px, size {s_raw:.2%}"
    )
    print(msg)
    assert c_fixed < 2.0 and s_fixed < 0.02, msg
    assert c_raw > 4 * c_fixed and c_raw > 8.0, msg


def test_scene_crops_of_a_distorting_camera_rectified_land_on_the_truth():
    """Flat leaves on the canopy plane under a distorting scene camera: crop positions from the rectified images
    within 10 mm of the truth; from the unrectified ones, with the same pinhole, several times further off."""
    canopy = 0.10
    over = {
        "row": {"canopy_height": [canopy, canopy], "num_leaves": 6, "first_leaf_x": 0.8, "max_tilt": 0.0},
        "platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.2}},
    }
    d = (-0.2, 0.05, 0.0, 0.0, 0.0)
    sc, sim = _sim("scene", d, over, render_hand=False)
    rect = Rectifier(sc.scene.lens)
    seg = SegmentationConfig(scale=2, min_area=80)
    fixed = CropLocalizer(rect.camera, sc.scene.base_from_camera, canopy, seg)
    raw = CropLocalizer(sc.scene.camera, sc.scene.base_from_camera, canopy, seg)
    errors = {"fixed": [], "raw": []}
    while sim.t < 2.0:
        _, events = sim.advance()
        if "scene" not in events:
            continue
        img = sim.render("scene")
        base_from_world = tf.invert(sim.world_from_base())
        truth = [tf.apply(base_from_world, lf.leaf.position) for lf in sim.leaves]
        for name, loc, image in (("fixed", fixed, rect.rectify(img)), ("raw", raw, img)):
            for det in loc.process(image, sim.t).detections:
                errors[name].append(min(np.linalg.norm(det.position[:2] - p[:2]) for p in truth))
    e_fixed, e_raw = np.max(errors["fixed"]), np.median(errors["raw"])
    msg = (
        f"{len(errors['fixed'])} detections: rectified max error {e_fixed * 1e3:.1f} mm; "
        f"unrectified median {e_raw * 1e3:.1f} mm"
    )
    print(msg)
    assert len(errors["fixed"]) >= 20, msg
    assert e_fixed < 0.010, msg
    assert e_raw > 3 * np.median(errors["fixed"]), msg


def test_the_simulators_camera_info_carries_the_lens_and_bad_lenses_fail_the_scenario():
    from spray_core.ros.conversions import camera_info_to_lens, ns_to_stamp
    from spray_sim.truth_messages import camera_messages

    sc, sim = _sim("hand", PLUMB_BOB, {"row": {"num_leaves": 1}}, publish_scene_camera=False)
    img = sim.render("hand")
    assert img.shape == (480, 640, 3)
    info, msg = camera_messages(sim, "hand", img, ns_to_stamp(5))
    assert info.distortion_model == "plumb_bob" and tuple(info.d) == PLUMB_BOB
    assert list(info.p) == [float(v) for v in sc.hand.camera.P.reshape(-1)]
    assert camera_info_to_lens(info) == sc.hand.lens and (msg.width, msg.height) == (640, 480)
    default = scenario.load_scenario(None, seed=3)
    assert not default.hand.distorted and not default.scene.distorted  # today's runs are unchanged
    with pytest.raises(InvalidInputError, match="camera 'hand': distortion model plumb_bob needs 5"):
        scenario.load_scenario(None, seed=3, overrides={"cameras": {"hand": {"distortion": [0.1, 0.0]}}})
    with pytest.raises(InvalidInputError, match="camera 'scene': unsupported distortion model 'fisheye'"):
        over = {"cameras": {"scene": {"distortion_model": "fisheye", "distortion": [0.1, 0.0, 0.0, 0.0]}}}
        scenario.load_scenario(None, seed=3, overrides=over)
