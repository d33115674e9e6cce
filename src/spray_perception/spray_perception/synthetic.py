"""Synthetic camera frames for the perception tests and benchmark: green textured leaf polygons
(spray_core.scene) on a brown, noisy soil background, with optional Gaussian blur and pixel noise. No rclpy.

The simulator has its own renderer (spray_sim); this one exists so the perception core can be tested and
benchmarked on its own against the exact projected moments of spray_core.scene.
"""

import cv2
import numpy as np

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.scene import Leaf, fill_polygons, leaf_outline, project_polygon

SOIL_RGB = (112, 86, 62)
LEAF_RGB = (46, 140, 42)
SUPERSAMPLE = 4


def down_looking_pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """world_from_camera of an optical frame at (x, y, z) looking straight down (optical z = world −z)."""
    R = tf.rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])
    return tf.make_transform(R, (x, y, z))


def soil_background(height: int, width: int, rng: np.random.Generator, rgb=SOIL_RGB) -> np.ndarray:
    """Brown soil with low-frequency brightness variation and clods (float32 RGB)."""
    low = rng.normal(0.0, 1.0, (max(2, height // 32), max(2, width // 32))).astype(np.float32)
    low = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    clods = rng.standard_normal((height, width), dtype=np.float32)
    clods = cv2.GaussianBlur(clods, (0, 0), 1.5)
    shade = 1.0 + 0.08 * low + 0.10 * clods
    return np.asarray(rgb, np.float32)[None, None, :] * shade[:, :, None]


def leaf_texture(height: int, width: int, rng: np.random.Generator, rgb=LEAF_RGB) -> np.ndarray:
    """Green with veins-like streaks and brightness variation (float32 RGB)."""
    n = rng.standard_normal((height, width), dtype=np.float32)
    n = cv2.GaussianBlur(n, (0, 0), 2.0)
    shade = 1.0 + 0.25 * n
    return np.asarray(rgb, np.float32)[None, None, :] * shade[:, :, None]


def coverage(camera: PinholeCamera, world_from_camera: np.ndarray, polygon_world: np.ndarray, ss: int = SUPERSAMPLE):
    """Fraction (0..1, float32) of each pixel's square covered by the projected polygon, like a real sensor
    integrates light over the pixel area (supersampled ss x ss; the residual edge bias is about 0.5/ss px).

    spray_core.scene.fill_polygons alone (cv2.fillPoly, LINE_8) also sets the pixels its edges cross, which
    puts the silhouette about half a pixel outside the true outline (area +3 % for a 60 px leaf).
    """
    h, w = camera.height, camera.width
    out = np.zeros((h, w), np.float32)
    patch, x0, y0 = coverage_patch(camera, world_from_camera, polygon_world, ss)
    if patch is not None:
        out[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]] = patch
    return out


def coverage_patch(camera: PinholeCamera, world_from_camera: np.ndarray, polygon_world: np.ndarray, ss: int):
    """(coverage of the polygon's bounding box, x0, y0), or (None, 0, 0) when it lies outside the image."""
    px = project_polygon(camera, world_from_camera, polygon_world)
    h, w = camera.height, camera.width
    x0, y0 = np.maximum(np.floor(px.min(axis=0)).astype(int) - 1, 0)
    x1, y1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 2, [w, h])
    if x1 <= x0 or y1 <= y0:
        return None, 0, 0
    big = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
    fill_polygons(big, [(px - [x0, y0] + 0.5) * ss - 0.5], 255)
    small = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return small.astype(np.float32) / 255.0, int(x0), int(y0)


def render_rgb(
    camera: PinholeCamera,
    world_from_camera: np.ndarray,
    leaves: list[Leaf],
    rng: np.random.Generator | None = None,
    noise_sigma: float = 0.0,
    blur_sigma: float = 0.0,
    leaf_colors: list | None = None,
) -> np.ndarray:
    """RGB uint8 frame of `leaves` (world polygons) seen by `camera` at `world_from_camera`."""
    rng = rng or np.random.default_rng(0)
    h, w = camera.height, camera.width
    img = soil_background(h, w, rng)
    shade = leaf_texture(h, w, rng, (1.0, 1.0, 1.0))[:, :, :1]
    for i, leaf in enumerate(leaves):
        a, x0, y0 = coverage_patch(camera, world_from_camera, leaf.world_polygon(), SUPERSAMPLE)
        if a is None:
            continue
        a = a[:, :, None]
        sl = np.s_[y0 : y0 + a.shape[0], x0 : x0 + a.shape[1]]
        rgb = np.asarray(leaf_colors[i] if leaf_colors else LEAF_RGB, np.float32)
        img[sl] = img[sl] * (1.0 - a) + (shade[sl] * rgb[None, None, :]) * a
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        img = img + np.float32(noise_sigma) * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def leaf_row(rng: np.random.Generator, xs, height: float, diameter=(0.03, 0.06)) -> list[Leaf]:
    """Flat leaves at base_link x = xs and z = height along a row: random outline, diameter in `diameter`, y
    within ±4 cm and yaw."""
    return [
        Leaf(
            leaf_outline(rng.uniform(*diameter), rng),
            np.array([x, rng.uniform(-0.04, 0.04), height]),
            yaw=rng.uniform(0, 2 * np.pi),
        )
        for x in xs
    ]


def hand_camera() -> PinholeCamera:
    """640x480 eye-in-hand camera (about 62° horizontal field of view)."""
    return PinholeCamera.from_fov(640, 480, np.deg2rad(62.0))


def scene_camera() -> PinholeCamera:
    """1296x966 scene camera (about 70° horizontal field of view)."""
    return PinholeCamera.from_fov(1296, 966, np.deg2rad(70.0))


def scene_camera_extrinsics(height: float = 0.9, forward: float = 0.3, pitch_down: float = np.deg2rad(50.0)):
    """base_link_from_scene_camera_optical: the camera at (forward, 0, height), looking forward and down."""
    # Body frame looks along +x; pitch it down about y (positive pitch about y turns +x towards −z).
    R_body = tf.rot_y(pitch_down)
    return tf.make_transform(R_body @ tf.OPTICAL_FROM_BODY.T, (forward, 0.0, height))
