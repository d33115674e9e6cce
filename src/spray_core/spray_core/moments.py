"""Image moments of a binary target mask and the paper's moment features.

Features (paper eq. 6, docs/PAPER.md): s = (xg, yg, s3) in pixels with
    xg = m10/m00,  yg = m01/m00,  s3 = k·sqrt((mu20 + mu02)/m00),
plus the area m00 and the orientation ½·atan2(2·mu11, mu20 − mu02) (the natural fourth feature, for the wrist roll).

We pick k = 2·√2: for a disc of radius r, (mu20 + mu02)/m00 = r²/2, so s3 is then the diameter of the equivalent
disc in pixels, a size anyone can read off an image. s3 shrinks as 1/Z, which is what holds the nozzle height.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InvalidInputError, NoTargetError, require_finite

SIZE_GAIN_K = 2.0 * np.sqrt(2.0)


@dataclass(frozen=True)
class ImageMoments:
    """Raw moments m_ij (i + j <= 3) about the pixel origin, and the centred ones, of a region in pixels."""

    m00: float
    m10: float
    m01: float
    m20: float
    m11: float
    m02: float
    m30: float = 0.0
    m21: float = 0.0
    m12: float = 0.0
    m03: float = 0.0

    @property
    def centroid(self) -> tuple[float, float]:
        return self.m10 / self.m00, self.m01 / self.m00

    @property
    def mu20(self) -> float:
        return self.m20 - self.m10 * self.m10 / self.m00

    @property
    def mu02(self) -> float:
        return self.m02 - self.m01 * self.m01 / self.m00

    @property
    def mu11(self) -> float:
        return self.m11 - self.m10 * self.m01 / self.m00

    def raw(self, i: int, j: int) -> float:
        return getattr(self, f"m{i}{j}")


@dataclass(frozen=True)
class MomentFeatures:
    """The feature vector of one target, in pixels (orientation in rad, area in px²)."""

    xg: float
    yg: float
    size: float
    area: float
    orientation: float

    def vector(self, dof: int = 3) -> np.ndarray:
        """s = (xg, yg, s3) for dof=3, with the orientation appended for dof=4."""
        if dof == 3:
            return np.array([self.xg, self.yg, self.size])
        if dof == 4:
            return np.array([self.xg, self.yg, self.size, self.orientation])
        raise InvalidInputError(f"dof must be 3 or 4, got {dof}")


def moments_from_mask(mask: np.ndarray) -> ImageMoments:
    """Moments of the non-zero pixels of a 2-D mask (pixel centres at integer coordinates)."""
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.size == 0:
        raise InvalidInputError(f"mask must be a non-empty 2-D array, got shape {mask.shape}")
    binary = (mask != 0).astype(np.uint8)
    m = cv2.moments(binary, binaryImage=True)
    if m["m00"] <= 0:
        raise NoTargetError("mask is empty: no target pixels")
    return ImageMoments(
        m["m00"], m["m10"], m["m01"], m["m20"], m["m11"], m["m02"], m["m30"], m["m21"], m["m12"], m["m03"]
    )


def polygon_moments(vertices: np.ndarray) -> ImageMoments:
    """Exact moments (order <= 3) of a simple polygon from Green's theorem; vertices (N, 2) in either winding.

    The independent reference for moments measured on rendered masks: a planar leaf projects to a polygon.
    """
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise InvalidInputError(f"polygon needs (N>=3, 2) vertices, got {v.shape}")
    require_finite("polygon vertices", v)
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    c = x0 * y1 - x1 * y0
    m00 = c.sum() / 2.0
    m10 = ((x0 + x1) * c).sum() / 6.0
    m01 = ((y0 + y1) * c).sum() / 6.0
    m20 = ((x0 * x0 + x0 * x1 + x1 * x1) * c).sum() / 12.0
    m02 = ((y0 * y0 + y0 * y1 + y1 * y1) * c).sum() / 12.0
    m11 = ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * c).sum() / 24.0
    m30 = ((x0**3 + x0**2 * x1 + x0 * x1**2 + x1**3) * c).sum() / 20.0
    m03 = ((y0**3 + y0**2 * y1 + y0 * y1**2 + y1**3) * c).sum() / 20.0
    m21 = ((x0**2 * (3 * y0 + y1) + 2 * x0 * x1 * (y0 + y1) + x1**2 * (y0 + 3 * y1)) * c).sum() / 60.0
    m12 = ((y0**2 * (3 * x0 + x1) + 2 * y0 * y1 * (x0 + x1) + y1**2 * (x0 + 3 * x1)) * c).sum() / 60.0
    sign = 1.0 if m00 >= 0 else -1.0
    if abs(m00) < 1e-12:
        raise NoTargetError("polygon has zero area")
    return ImageMoments(*(sign * np.array([m00, m10, m01, m20, m11, m02, m30, m21, m12, m03])))


def features_from_moments(moments: ImageMoments, k: float = SIZE_GAIN_K) -> MomentFeatures:
    if not moments.m00 > 0:
        raise NoTargetError("zero-area region: no target")
    require_finite("moments", [moments.m00, moments.m10, moments.m01, moments.m20, moments.m11, moments.m02])
    xg, yg = moments.centroid
    spread = (moments.mu20 + moments.mu02) / moments.m00
    size = k * np.sqrt(max(spread, 0.0))
    orientation = 0.5 * np.arctan2(2.0 * moments.mu11, moments.mu20 - moments.mu02)
    return MomentFeatures(float(xg), float(yg), float(size), float(moments.m00), float(orientation))


def enclosing_diameter_from_mask(mask: np.ndarray, centroid, offset=(0.0, 0.0), scale: float = 1.0) -> float:
    """Diameter (px) of the smallest circle centred on `centroid` that holds the region: the paper's leaf diameter
    d, in the image. `offset`/`scale` map the mask's pixel coordinates to the full image's (a cropped or reduced
    mask). Boundary pixel centres lie half a pixel inside the outline, hence the + scale."""
    binary = (np.asarray(mask) != 0).astype(np.uint8)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise NoTargetError("mask is empty: no target pixels")
    pts = np.vstack([c.reshape(-1, 2) for c in contours]).astype(float)
    pts = (pts + 0.5) * scale - 0.5 + np.asarray(offset, dtype=float)
    return float(2.0 * np.max(np.linalg.norm(pts - np.asarray(centroid, dtype=float), axis=1)) + scale)


def features_from_mask(mask: np.ndarray, k: float = SIZE_GAIN_K) -> MomentFeatures:
    return features_from_moments(moments_from_mask(mask), k)
