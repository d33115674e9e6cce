"""Camera rendering of the crop row: textured soil, textured leaves, sensor noise, motion blur. No ROS import.

Everything visible is planar, so every surface is drawn with one homography:
* the ground (odom z = 0): a pre-rendered, periodic soil tile warped into the image with `cv2.warpPerspective`
  (BORDER_WRAP repeats the tile, so the ground is endless);
* each leaf: its pre-rendered texture (veins, mottling, shading) warped into the leaf's bounding box only, and
  composited through the leaf's exact polygon silhouette (`spray_core.scene.fill_polygons`, sub-pixel), so the
  rendered blob's moments match `spray_core.scene.projected_moments` (the ground truth);
* pixel noise from a pre-computed Gaussian table (a random window per frame, saturating cv2.add/subtract);
* motion blur: a short linear kernel along the image motion, during the exposure, of the point the optical
  axis sees on the ground;
* a lens with distortion (`DistortedRenderer`): the ideal image, rendered a margin larger, seen through the
  lens (spray_core.lens.distorting_map, one cv2.remap), then the sensor noise.
Images are RGB uint8 (H, W, 3).
"""

from __future__ import annotations

import cv2
import numpy as np

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.lens import LensModel, distorting_map, padded_camera
from spray_core.scene import fill_polygons

from .world import CropLeaf

_NOISE_PAD = 64
# The ground warp is the costliest step: nearest-texel sampling followed by the lens PSF (a 3x3 Gaussian over
# the whole image) costs a third of bilinear sampling and looks the same at 1-2 px per texel.
_INTERPOLATION = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR}
_LIGHT = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])  # sun direction (odom), from above


def _periodic_noise(rng: np.random.Generator, size: int, sigmas_px, weights) -> np.ndarray:
    """Sum of Gaussian-filtered white noises (periodic: filtered in the Fourier domain), unit std."""
    white = rng.standard_normal((size, size))
    spec = np.fft.rfft2(white)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f2 = fx * fx + fy * fy
    gain = sum(w * np.exp(-2.0 * (np.pi * s) ** 2 * f2) * s for s, w in zip(sigmas_px, weights, strict=True))
    out = np.fft.irfft2(spec * gain, s=(size, size))
    return (out - out.mean()) / (out.std() + 1e-12)


def make_soil_texture(cfg: dict, rng: np.random.Generator) -> np.ndarray:
    """Periodic RGB soil tile (size x size): brown, grain, dark moist patches, pebbles (no green)."""
    size = int(cfg["tile_size"])
    res = float(cfg["resolution"])
    if size < 64 or not res > 0:
        raise InvalidInputError(f"soil tile_size must be >= 64 and resolution > 0, got {size}, {res}")
    base = np.asarray(cfg["base_color"], np.float32)
    grain = _periodic_noise(rng, size, [0.7, 2.5, 8.0], [1.0, 0.7, 0.5]).astype(np.float32)
    patches = _periodic_noise(rng, size, [0.04 / res, 0.12 / res], [1.0, 0.6]).astype(np.float32)
    frac = float(cfg.get("dark_patch_fraction", 0.25))
    thr = np.quantile(patches, 1.0 - frac) if frac > 0 else np.inf
    dark = np.clip((patches - thr) / 0.4, 0.0, 1.0)  # soft edges
    lum = 1.0 + 0.16 * grain - 0.35 * dark + 0.06 * patches
    tex = base[None, None, :] * lum[..., None]
    tex[..., 2] *= 1.0 - 0.08 * dark  # moist patches are a little less blue-ish/grey: stay brown
    img = np.clip(tex, 0, 255).astype(np.uint8)
    # Pebbles: grey-brown ellipses with a lit side, drawn wrapped around the tile edges.
    lo, hi = (float(v) / res for v in cfg["stone_radius"])
    for _ in range(int(cfg["num_stones"])):
        cx, cy = rng.uniform(0, size, 2)
        a = rng.uniform(lo, hi)
        b = a * rng.uniform(0.5, 1.0)
        ang = rng.uniform(0, 180)
        grey = rng.uniform(105, 175)
        col = np.array([grey * 1.05, grey * 0.97, grey * 0.85])
        for dx in (-size, 0, size):
            for dy in (-size, 0, size):
                x, y = cx + dx, cy + dy
                if -hi <= x <= size + hi and -hi <= y <= size + hi:
                    c = (int(x), int(y))
                    cv2.ellipse(
                        img,
                        c,
                        (int(a * 1.15), int(b * 1.15)),
                        ang,
                        0,
                        360,
                        tuple(float(v) for v in base * 0.55),
                        -1,
                        cv2.LINE_AA,
                    )  # shadow
                    cv2.ellipse(img, c, (int(a), int(b)), ang, 0, 360, tuple(float(v) for v in col), -1, cv2.LINE_AA)
                    cv2.ellipse(
                        img,
                        (int(x - 0.25 * a), int(y - 0.25 * b)),
                        (max(int(a * 0.45), 1), max(int(b * 0.4), 1)),
                        ang,
                        0,
                        360,
                        tuple(float(min(v * 1.2, 255)) for v in col),
                        -1,
                        cv2.LINE_AA,
                    )
    return img


def make_leaf_texture(leaf: CropLeaf, res: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """RGB texture of a leaf in its own plane and the 3x3 map leaf-plane (x, y, 1) -> texel (col, row, 1).

    Midrib along the leaf's x axis (broad end at +x, tip at -x, as `leaf_outline` draws it), secondary veins,
    low-frequency mottling, and the Lambertian shading of the leaf's tilt under a fixed sun.
    """
    d = leaf.diameter
    size = int(np.ceil(d / res)) + 8
    half = size / 2.0
    color = np.asarray(leaf.leaf.color, np.float32)
    mottle = _periodic_noise(rng, size, [size / 12.0, size / 30.0], [1.0, 0.5]).astype(np.float32)
    fine = rng.standard_normal((size, size)).astype(np.float32)
    lum = 1.0 + 0.10 * mottle + 0.04 * fine
    tex = color[None, None, :] * lum[..., None]
    vein = np.clip(color * np.array([1.35, 1.25, 1.1]) + np.array([25, 20, 0]), 0, 255)
    vein_col = tuple(float(v) for v in vein)
    scale = 1.0 / res

    def px(x, y):
        return (int(round((x * scale + half) * 16)), int(round((y * scale + half) * 16)))

    r = d / 2.0
    thick = max(1, int(round(0.0008 / res)))
    tex_u8 = np.clip(tex, 0, 255).astype(np.uint8)
    cv2.line(tex_u8, px(r, 0), px(-r, 0), vein_col, thick, cv2.LINE_AA, 4)
    n_side = int(rng.integers(4, 7))
    for k in range(n_side):
        x0 = r * (0.7 - 1.3 * (k + 0.5) / n_side)
        for side in (-1.0, 1.0):
            ang = np.deg2rad(rng.uniform(40, 55))
            length = r * rng.uniform(0.45, 0.7)
            x1 = x0 - length * np.cos(ang)
            y1 = side * length * np.sin(ang)
            cv2.line(tex_u8, px(x0, 0), px(x1, y1), vein_col, max(1, thick // 2), cv2.LINE_AA, 4)
    tex_u8 = cv2.GaussianBlur(tex_u8, (3, 3), 0.6)
    shade = 0.72 + 0.28 * max(0.0, float(leaf.normal @ _LIGHT))
    tex_u8 = cv2.convertScaleAbs(tex_u8, alpha=shade)
    tex_from_leaf = np.array([[scale, 0.0, half], [0.0, scale, half], [0.0, 0.0, 1.0]])
    return tex_u8, tex_from_leaf


def plane_homography(camera: PinholeCamera, world_from_camera: np.ndarray, world_from_plane: np.ndarray):
    """3x3 map from plane coordinates (x, y, 1) (the plane's z = 0) to pixels (u, v, 1)."""
    cam_from_plane = tf.invert(world_from_camera) @ world_from_plane
    return camera.K @ np.column_stack([cam_from_plane[:3, 0], cam_from_plane[:3, 1], cam_from_plane[:3, 3]])


class NoiseTable:
    """Additive Gaussian pixel noise from a pre-computed table: a random window per frame, saturating adds."""

    def __init__(self, height: int, width: int, sigma: float, rng: np.random.Generator):
        self.sigma = float(sigma)
        self.rng = rng
        if self.sigma > 0:
            n = rng.normal(0.0, self.sigma, (height + _NOISE_PAD, width + _NOISE_PAD, 3))
            n = np.clip(np.round(n), -255, 255)
            self.pos = np.maximum(n, 0).astype(np.uint8)
            self.neg = np.maximum(-n, 0).astype(np.uint8)
        self.h, self.w = height, width

    def apply(self, img: np.ndarray) -> np.ndarray:
        if self.sigma <= 0:
            return img
        dy, dx = (int(v) for v in self.rng.integers(0, _NOISE_PAD, 2))
        cv2.add(img, self.pos[dy : dy + self.h, dx : dx + self.w], dst=img)
        cv2.subtract(img, self.neg[dy : dy + self.h, dx : dx + self.w], dst=img)
        return img


def motion_blur_kernel(displacement) -> np.ndarray | None:
    """linear kernel for the image motion `displacement` (px) over the exposure; None below 1 px."""
    d = np.asarray(displacement, float)
    length = float(np.hypot(*d))
    if not np.isfinite(length) or length < 1.0:
        return None
    length = min(length, 41.0)
    d = d / np.hypot(*d) * length
    k = 2 * int(np.ceil(length / 2.0)) + 1
    kernel = np.zeros((k, k), np.float32)
    c = (k - 1) / 2.0
    p0 = (int(round((c - d[0] / 2) * 16)), int(round((c - d[1] / 2) * 16)))
    p1 = (int(round((c + d[0] / 2) * 16)), int(round((c + d[1] / 2) * 16)))
    cv2.line(kernel, p0, p1, 1.0, 1, cv2.LINE_AA, 4)
    s = kernel.sum()
    if s <= 0:
        return None
    return kernel / s


class CameraRenderer:
    """Renders one camera's view of the ground and the leaves (RGB uint8)."""

    def __init__(
        self,
        camera: PinholeCamera,
        soil: np.ndarray,
        soil_resolution: float,
        leaves: list[CropLeaf],
        leaf_textures: list[tuple[np.ndarray, np.ndarray]],
        noise_sigma: float = 0.0,
        rng: np.random.Generator | None = None,
        ground_interpolation: str = "nearest",
        psf_sigma: float = 0.7,
        ground_scale: int = 1,
    ):
        if ground_interpolation not in _INTERPOLATION:
            raise InvalidInputError(f"ground_interpolation must be one of {sorted(_INTERPOLATION)}")
        self.ground_flags = _INTERPOLATION[ground_interpolation]
        self.psf_sigma = float(psf_sigma)
        if ground_scale not in (1, 2):
            raise InvalidInputError(f"ground_scale must be 1 or 2, got {ground_scale}")
        self.ground_scale = int(ground_scale)
        # full-resolution pixel (u, v) -> the half-resolution pixel that cv2.resize samples (centres)
        self._half = np.array([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
        self.camera = camera
        self.soil = np.ascontiguousarray(soil)
        self.soil_res = float(soil_resolution)
        self.tile_m = self.soil.shape[1] * self.soil_res
        self.leaves = leaves
        self.textures = leaf_textures
        self.polygons = [lf.leaf.world_polygon() for lf in leaves]
        self.centroids = np.array([lf.leaf.position for lf in leaves]).reshape(-1, 3)
        self.radii = np.array([lf.diameter / 2.0 for lf in leaves])
        self.rng = rng or np.random.default_rng(0)
        self.noise = NoiseTable(camera.height, camera.width, noise_sigma, self.rng)
        self._tex_from_plane = np.diag([1.0 / self.soil_res, 1.0 / self.soil_res, 1.0])
        corners = np.array(
            [[0, 0], [camera.width - 1, 0], [0, camera.height - 1], [camera.width - 1, camera.height - 1]], float
        )
        self._corner_rays = camera.ray(corners)
        self._centre = np.array([camera.cx, camera.cy])
        self._visible_key: bytes | None = None
        self._visible: list = []

    # --------------------------------------------------------------------------------------------- pieces
    def render_ground(self, world_from_camera: np.ndarray) -> np.ndarray:
        rays_world = self._corner_rays @ world_from_camera[:3, :3].T
        if np.any(rays_world[:, 2] > -0.02):
            raise InvalidInputError("the camera sees the horizon: the ground renderer needs a downward view")
        # The tile repeats: put the plane origin on a tile corner near the camera (keeps the warp precise).
        origin = np.floor(world_from_camera[:2, 3] / self.tile_m) * self.tile_m
        world_from_plane = tf.make_transform(None, [origin[0], origin[1], 0.0])
        H = plane_homography(self.camera, world_from_camera, world_from_plane)
        H = H @ np.linalg.inv(self._tex_from_plane)
        size = (self.camera.width, self.camera.height)
        if self.ground_scale == 1:
            return cv2.warpPerspective(self.soil, H, size, flags=self.ground_flags, borderMode=cv2.BORDER_WRAP)
        # half resolution, then a bilinear upscale: a quarter of the warp, and the upscale is the lens blur
        half = cv2.warpPerspective(
            self.soil,
            self._half @ H,
            ((size[0] + 1) // 2, (size[1] + 1) // 2),
            flags=self.ground_flags,
            borderMode=cv2.BORDER_WRAP,
        )
        return cv2.resize(half, size, interpolation=cv2.INTER_LINEAR)

    def visible_leaves(self, world_from_camera: np.ndarray) -> list[tuple[int, np.ndarray, float]]:
        """(index, pixel polygon, depth) of the leaves in front of the camera in the image, far first."""
        key = world_from_camera.tobytes()
        if key == self._visible_key:  # the same pose again (render, then the ground truth of that frame)
            return self._visible
        self._visible = self._visible_leaves(world_from_camera)
        self._visible_key = key
        return self._visible

    def _visible_leaves(self, world_from_camera: np.ndarray) -> list[tuple[int, np.ndarray, float]]:
        cam_from_world = tf.invert(world_from_camera)
        c_cam = tf.apply(cam_from_world, self.centroids)
        cam = self.camera
        out = []
        for i in np.flatnonzero(c_cam[:, 2] - self.radii > 1e-3):
            # quick reject with the enclosing circle
            z = c_cam[i, 2] - self.radii[i]
            u = cam.fx * c_cam[i, 0] / c_cam[i, 2] + cam.cx
            v = cam.fy * c_cam[i, 1] / c_cam[i, 2] + cam.cy
            rad_px = cam.fx * self.radii[i] / z * 1.5 + 2
            if u + rad_px < 0 or v + rad_px < 0 or u - rad_px > cam.width or v - rad_px > cam.height:
                continue
            pts = tf.apply(cam_from_world, self.polygons[i])
            if np.any(pts[:, 2] <= 1e-6):
                continue
            out.append((int(i), cam.project(pts), float(c_cam[i, 2])))
        out.sort(key=lambda e: -e[2])
        return out

    def draw_leaves(self, img: np.ndarray, world_from_camera: np.ndarray) -> list[int]:
        h, w = img.shape[:2]
        drawn = []
        for i, poly, _ in self.visible_leaves(world_from_camera):
            x0, y0 = np.floor(poly.min(axis=0)).astype(int) - 1
            x1, y1 = np.ceil(poly.max(axis=0)).astype(int) + 2
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            tex, tex_from_leaf = self.textures[i]
            H = plane_homography(self.camera, world_from_camera, self.leaves[i].leaf.pose)
            H = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1.0]]) @ H @ np.linalg.inv(tex_from_leaf)
            patch = cv2.warpPerspective(
                tex, H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            fill_polygons(mask, [poly - np.array([x0, y0])], 255)
            roi = img[y0:y1, x0:x1]
            cv2.copyTo(patch, mask, roi)
            drawn.append(i)
        return drawn

    def image_motion(self, world_from_camera: np.ndarray, world_from_camera_start: np.ndarray) -> np.ndarray:
        """Pixel displacement, over the exposure, of the ground point on the optical axis."""
        axis = world_from_camera[:3, 2]
        o = world_from_camera[:3, 3]
        if axis[2] >= -1e-6:
            return np.zeros(2)
        p = o + axis * (-o[2] / axis[2])
        q = tf.apply(tf.invert(world_from_camera_start), p)
        if q[2] <= 1e-6:
            return np.zeros(2)
        return self.camera.project(q)[0] - self._centre

    # ---------------------------------------------------------------------------------------------- frame
    def render(
        self, world_from_camera: np.ndarray, world_from_camera_start: np.ndarray | None = None, noise: bool = True
    ) -> np.ndarray:
        """The image of the camera at `world_from_camera` (the pose at the end of the exposure). With the pose
        at the start of the exposure, the image is blurred along the motion."""
        img = self.render_ground(world_from_camera)
        self.draw_leaves(img, world_from_camera)
        kernel = None
        if world_from_camera_start is not None:
            kernel = motion_blur_kernel(self.image_motion(world_from_camera, world_from_camera_start))
        if kernel is not None:  # the motion smears more than the PSF
            img = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        elif self.psf_sigma > 0 and self.ground_scale == 1:
            img = cv2.GaussianBlur(img, (3, 3), self.psf_sigma, borderType=cv2.BORDER_REPLICATE)
        if noise:
            self.noise.apply(img)
        return img


class DistortedRenderer:
    """A camera with a distorting lens: renders the ideal pinhole image of `lens.camera`'s K, `pad` pixels larger
    on every side (`make_inner(camera)` builds that CameraRenderer, without noise), warps it through the lens and
    adds the sensor noise. `visible_leaves` stays in the ideal camera's pixels (the ground truth's geometry)."""

    def __init__(self, lens: LensModel, make_inner, noise_sigma: float = 0.0, rng: np.random.Generator | None = None):
        if lens.is_ideal:
            raise InvalidInputError("DistortedRenderer needs a lens with distortion")
        self.lens = lens
        self.camera = lens.camera
        map_x, map_y, self.pad = distorting_map(lens)
        # fixed-point maps (1/32 px): the remap costs half of the float maps' (1.4 against 2.6 ms at 640x480)
        self.maps = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        self.inner = make_inner(padded_camera(lens.rectified, self.pad))
        self.geometry = make_inner(lens.rectified)  # culling and polygons in the unpadded ideal image
        self.noise = NoiseTable(self.camera.height, self.camera.width, noise_sigma, rng or np.random.default_rng(0))

    def visible_leaves(self, world_from_camera: np.ndarray) -> list[tuple[int, np.ndarray, float]]:
        return self.geometry.visible_leaves(world_from_camera)

    def render(
        self, world_from_camera: np.ndarray, world_from_camera_start: np.ndarray | None = None, noise: bool = True
    ) -> np.ndarray:
        ideal = self.inner.render(world_from_camera, world_from_camera_start, noise=False)
        img = cv2.remap(ideal, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if noise:
            self.noise.apply(img)
        return img
