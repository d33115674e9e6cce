"""Lens distortion of a calibrated camera (sensor_msgs/CameraInfo's plumb_bob and rational_polynomial, OpenCV's
model) and the rectification that turns a distorted image into the ideal pinhole image the core works on. No rclpy.

- `LensModel`: the raw image's intrinsics K, the model and its coefficients D, the rectification rotation R and
  the ideal camera `rectified` (CameraInfo's P[:3, :3]; K when P is unset) the features are computed in.
- `Rectifier`: the image remap of a LensModel, its maps computed once (cv2.initUndistortRectifyMap: for each pixel
  of the rectified image the raw pixel it comes from), then one cv2.remap per frame. Chosen over undistorting the
  blob's outline and taking its polygon moments (scripts/bench_undistortion.py measures both: remap 1.4-2 ms a
  hand frame, 7 ms a scene frame, against 0.6 ms for the outline; both within 0.2 px of the exact centroid): the
  outline is cheaper, but the remap hands every consumer (segmentation, the target tracker with its ROI, border
  rule and enclosing diameter, the crop detector, the soil's optical flow) the same ideal image, so none of them
  needs a distorted variant.
- `distorting_map`: the opposite direction, for a simulator that renders the ideal image and must show it
  through the lens: for each raw (distorted) pixel, the ideal pixel it sees (cv2.undistortPoints, iterated to
  convergence, over the pixel grid). initUndistortRectifyMap's map goes the other way (for each rectified pixel
  the raw one) and is the rectifier's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import PinholeCamera
from .errors import InvalidInputError

# CameraInfo distortion_model -> number of coefficients (sensor_msgs/distortion_models.hpp; OpenCV's order)
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class LensModel:
    camera: PinholeCamera  # intrinsics K of the raw image
    model: str = "plumb_bob"
    coefficients: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)  # D: k1, k2, p1, p2, k3 (, k4, k5, k6 rational)
    rotation: tuple = _IDENTITY  # R, row-major (monocular: identity)
    rectified: PinholeCamera | None = field(default=None)  # P[:3, :3]; None: K

    def __post_init__(self):
        d = tuple(float(v) for v in self.coefficients)
        object.__setattr__(self, "coefficients", d)
        if not np.all(np.isfinite(d)):
            raise InvalidInputError(f"distortion coefficients must be finite, got {list(d)}")
        if any(d):
            if self.model not in DISTORTION_MODELS:
                raise InvalidInputError(
                    f"unsupported distortion model {self.model!r} with D={list(d)} "
                    f"(supported: {', '.join(DISTORTION_MODELS)})"
                )
            n = DISTORTION_MODELS[self.model]
            if len(d) != n:
                raise InvalidInputError(f"distortion model {self.model} needs {n} coefficients, got {len(d)}")
        r = np.asarray(self.rotation, dtype=float).reshape(-1)
        if r.size != 9 or not np.all(np.isfinite(r)):
            raise InvalidInputError(f"rectification rotation R must be 9 finite numbers, got {r.tolist()}")
        if not np.any(r):
            r = np.asarray(_IDENTITY)  # an unset R
        R = r.reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InvalidInputError(f"rectification R is not a rotation: {r.tolist()}")
        object.__setattr__(self, "rotation", tuple(float(v) for v in r))
        if self.rectified is None:
            object.__setattr__(self, "rectified", self.camera)
        elif (self.rectified.width, self.rectified.height) != (self.camera.width, self.camera.height):
            raise InvalidInputError("the rectified camera must have the raw image's size")

    @property
    def is_ideal(self) -> bool:
        """No distortion and no rectification: the raw image is already the ideal pinhole image (of K)."""
        return not any(self.coefficients) and self.rotation == _IDENTITY and self.rectified == self.camera

    @property
    def D(self) -> np.ndarray:
        return np.asarray(self.coefficients, dtype=float)

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=float).reshape(3, 3)

    def distort(self, ideal_pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of the rectified camera -> (N, 2) pixels of the raw image (the lens's forward model)."""
        uv = np.atleast_2d(np.asarray(ideal_pixels, dtype=float))
        rays = np.hstack([self.rectified.normalize(uv), np.ones((len(uv), 1))]) @ self.R  # R^T: back to the raw
        pts, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.camera.K, self.D)
        return pts.reshape(-1, 2)

    def undistort(self, raw_pixels: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 2) pixels of the rectified camera (iterated to 1e-9 of the normalized
        coordinates: OpenCV's default five iterations leave tenths of a pixel at the corners of a strong lens)."""
        uv = np.atleast_2d(np.asarray(raw_pixels, dtype=float)).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
        out = cv2.undistortPoints(uv, self.camera.K, self.D, None, self.R, self.rectified.K, criteria)
        return out.reshape(-1, 2)


class Rectifier:
    """Raw image -> the rectified (ideal pinhole) image of `lens.rectified`; the identity for an ideal lens."""

    def __init__(self, lens: LensModel, interpolation: int = cv2.INTER_LINEAR):
        self.lens = lens
        self.interpolation = interpolation
        self._maps = None
        if not lens.is_ideal:
            size = (lens.camera.width, lens.camera.height)
            # fixed-point maps: remap is about twice as fast as with float maps
            self._maps = cv2.initUndistortRectifyMap(
                lens.camera.K, lens.D, lens.R, lens.rectified.K, size, cv2.CV_16SC2
            )

    @property
    def camera(self) -> PinholeCamera:
        """The ideal camera the rectified image (and every feature computed on it) belongs to."""
        return self.lens.rectified

    def rectify(self, image: np.ndarray) -> np.ndarray:
        """The rectified image (same size; pixels that see beyond the raw image are black). InvalidInputError for
        an image whose size is not the lens's."""
        h, w = image.shape[:2]
        if (w, h) != (self.lens.camera.width, self.lens.camera.height):
            raise InvalidInputError(
                f"image is {w}x{h} but the lens was calibrated for {self.lens.camera.width}x{self.lens.camera.height}"
            )
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], self.interpolation, borderMode=cv2.BORDER_CONSTANT)


def distorting_map(lens: LensModel, margin: int = 2) -> tuple[np.ndarray, np.ndarray, int]:
    """The remap that shows an ideal image through the lens: (map_x, map_y, pad) with map_x/map_y (H, W) float32,
    for each raw pixel the position it samples in an ideal image of `lens.rectified`'s intrinsics rendered `pad`
    pixels larger on every side (a barrel lens sees beyond the ideal image's border: pad covers it)."""
    cam = lens.camera
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    ideal = lens.undistort(np.stack([u.ravel(), v.ravel()], axis=1))
    if not np.all(np.isfinite(ideal)):
        raise InvalidInputError(f"the lens {lens.model} D={list(lens.coefficients)} does not invert over the image")
    over = max(0.0, -ideal[:, 0].min(), -ideal[:, 1].min(), ideal[:, 0].max() - (cam.width - 1))
    over = max(over, ideal[:, 1].max() - (cam.height - 1))
    pad = int(np.ceil(over)) + int(margin)
    if pad > 2 * max(cam.width, cam.height):
        raise InvalidInputError(f"the lens D={list(lens.coefficients)} sees {over:.0f} px beyond the ideal image")
    ideal += pad
    return (
        ideal[:, 0].reshape(cam.height, cam.width).astype(np.float32),
        ideal[:, 1].reshape(cam.height, cam.width).astype(np.float32),
        pad,
    )


def padded_camera(camera: PinholeCamera, pad: int) -> PinholeCamera:
    """The same pinhole camera with `pad` pixels more on every side (principal point shifted with them)."""
    return PinholeCamera(
        camera.width + 2 * pad, camera.height + 2 * pad, camera.fx, camera.fy, camera.cx + pad, camera.cy + pad
    )
