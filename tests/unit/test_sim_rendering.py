"""spray_sim.rendering: the rendered leaf blob matches the exact projected polygon, soil is not green,
the ground homography is the camera projection, noise and motion blur behave."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.moments import features_from_moments
from spray_core.scene import Leaf, leaf_outline, project_polygon, projected_moments
from spray_sim.rendering import (
    CameraRenderer,
    NoiseTable,
    make_leaf_texture,
    make_soil_texture,
    motion_blur_kernel,
    plane_homography,
)
from spray_sim.scenario import load_scenario
from spray_sim.world import CropLeaf

CAM = PinholeCamera(640, 480, 566.0, 566.0, 319.5, 239.5)
DOWN = np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # optical z down, x right


@pytest.fixture(scope="module")
def soil():
    cfg = dict(load_scenario(None).soil, tile_size=512)
    return make_soil_texture(cfg, np.random.default_rng(0)), cfg["resolution"]


def _leaf(d=0.045, pos=(0.0, 0.0, 0.12), yaw=0.7, roll=0.05, pitch=-0.08, seed=2):
    rng = np.random.default_rng(seed)
    leaf = Leaf(leaf_outline(d, rng), position=np.array(pos), yaw=yaw, roll=roll, pitch=pitch, color=(50, 140, 45))
    return CropLeaf(leaf, pos[2])


def _renderer(soil, leaves, **kw):
    tex, res = soil
    textures = [make_leaf_texture(lf, 0.0002, np.random.default_rng(lf.leaf_id)) for lf in leaves]
    return CameraRenderer(CAM, tex, res, leaves, textures, **kw)


def _green_mask(img):
    r, g = img[..., 0].astype(int), img[..., 1].astype(int)
    return (g - r) > 40


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.013, -0.021), (-0.03, 0.02)])
def test_leaf_blob_centroid_matches_exact_projection(soil, offset):
    crop = _leaf()
    depth = 2.8 * crop.diameter
    pose = tf.make_transform(DOWN, [offset[0], offset[1], crop.canopy_height + depth])
    rend = _renderer(soil, [crop], noise_sigma=0.0)
    img = rend.render(pose, noise=False)
    mask = _green_mask(img)
    assert mask.sum() > 1000
    vv, uu = np.nonzero(mask)
    truth = features_from_moments(projected_moments(CAM, pose, crop.leaf.world_polygon()))
    assert abs(uu.mean() - truth.xg) < 1.0 and abs(vv.mean() - truth.yg) < 1.0
    assert mask.sum() == pytest.approx(truth.area, rel=0.03)


def test_soil_is_brown_textured_and_not_green(soil):
    tex, _ = soil
    mean = tex.reshape(-1, 3).mean(axis=0)
    assert mean[0] > mean[1] > mean[2]  # brown: R > G > B
    assert np.mean(_green_mask(tex)) < 1e-3
    assert tex.reshape(-1, 3).std(axis=0).min() > 8.0  # textured, not flat
    # periodic: the tile wraps without a seam (the wrap-around step is like an interior step)
    seam = np.abs(tex[0].astype(float) - tex[-1].astype(float)).mean()
    inner = np.abs(tex[1].astype(float) - tex[2].astype(float)).mean()
    assert seam < 2.5 * inner + 5


def test_leaf_texture_has_veins_and_colour_variation():
    tex, tex_from_leaf = make_leaf_texture(_leaf(), 0.0002, np.random.default_rng(0))
    centre = tex.shape[0] // 2
    g = tex[..., 1].astype(float)
    assert g.std() > 4.0
    # the midrib runs along the leaf x axis through the centre: brighter than the blade beside it
    assert g[centre - 1 : centre + 2, 40:-40].mean() > g[centre + 25 : centre + 35, 40:-40].mean() + 10
    assert np.allclose(tex_from_leaf @ [0, 0, 1], [tex.shape[1] / 2, tex.shape[0] / 2, 1])


def test_plane_homography_is_the_camera_projection():
    rng = np.random.default_rng(3)
    pose = tf.make_transform(DOWN @ tf.rot_x(0.05), [0.2, -0.3, 0.35])
    plane = tf.make_transform(tf.rpy_matrix(0.1, -0.05, 0.4), [0.21, -0.28, 0.05])
    H = plane_homography(CAM, pose, plane)
    xy = rng.uniform(-0.05, 0.05, (20, 2))
    world = tf.apply(plane, np.column_stack([xy, np.zeros(20)]))
    uvw = (H @ np.column_stack([xy, np.ones(20)]).T).T
    assert np.allclose(uvw[:, :2] / uvw[:, 2:], project_polygon(CAM, pose, world), atol=1e-9)


def test_ground_renders_the_soil_tile_at_the_right_place(soil):
    """A camera straight down at height h sees the texel under its optical centre at the principal point."""
    tex, res = soil
    rend = _renderer(soil, [], noise_sigma=0.0, psf_sigma=0.0, ground_interpolation="linear")
    x, y = 100 * res + 3 * tex.shape[0] * res, 200 * res  # a texel centre (wraps 3 tiles away)
    img = rend.render(tf.make_transform(DOWN, [x, y, 0.3]), noise=False)
    assert np.abs(img[240, 320].astype(int) - tex[200, 100].astype(int)).max() <= 12


def test_noise_table_statistics():
    img = np.full((480, 640, 3), 128, np.uint8)
    noise = NoiseTable(480, 640, 3.0, np.random.default_rng(0))
    out = noise.apply(img.copy())
    diff = out.astype(float) - 128
    assert abs(diff.mean()) < 0.05 and diff.std() == pytest.approx(3.0, rel=0.05)
    assert not np.array_equal(noise.apply(img.copy()), out)  # a new window each frame


def test_motion_blur_kernel_direction_and_normalisation():
    assert motion_blur_kernel([0.3, 0.4]) is None
    k = motion_blur_kernel([6.0, 0.0])
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    ys, xs = np.nonzero(k > 1e-3)
    assert np.ptp(xs) >= 5 and np.ptp(ys) <= 2


def test_motion_blur_smears_along_the_motion(soil):
    crop = _leaf(yaw=0.0, roll=0.0, pitch=0.0)
    pose = tf.make_transform(DOWN, [0.0, 0.0, 0.25])
    start = tf.make_transform(DOWN, [0.0, 0.004, 0.25])  # moved along world -y = image +u during exposure
    rend = _renderer(soil, [crop], noise_sigma=0.0)
    sharp = rend.render(pose, noise=False)
    blurred = rend.render(pose, start, noise=False)
    motion = rend.image_motion(pose, start)
    assert abs(motion[0]) > 5 and abs(motion[1]) < 1e-6
    gx = lambda im: np.abs(np.diff(im[..., 1].astype(float), axis=1)).mean()  # noqa: E731
    gy = lambda im: np.abs(np.diff(im[..., 1].astype(float), axis=0)).mean()  # noqa: E731
    assert gx(blurred) < 0.7 * gx(sharp)
    assert gx(blurred) / gy(blurred) < 0.8 * gx(sharp) / gy(sharp)
