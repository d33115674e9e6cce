"""Leaf segmentation of an RGB image: excess green, Otsu's threshold refined to the midpoint of the class
means with an absolute floor, morphology, connected components with area filtering. No rclpy.

The rule for images that hold no leaf at all
--------------------------------------------
Otsu's method always splits a histogram in two, so on pure soil it would cut the soil's own noise in half and
report half the image as "leaf". We therefore threshold the excess green ExG/2 = (2G − R − B)/2 (saturated to
0..255) at no less than ``min_threshold``, an absolute level that soil (brown: R > G > B, so ExG <= 0 before
noise) reaches only through pixel noise and that every leaf colour passes easily (a mid green such as
(40, 150, 40) has ExG/2 = 110); and when the mean ExG/2 of the pixels above the threshold exceeds the mean of
those below by less than ``min_contrast``, or no pixel is above it, the image is declared empty. Isolated
noise pixels that pass the floor are removed by the opening and by the minimum blob area. Both numbers are
parameters (config/perception.yaml).
"""

from dataclasses import dataclass

import cv2
import numpy as np

from spray_core.config import setting
from spray_core.errors import InvalidInputError


@dataclass(frozen=True)
class SegmentationConfig:
    """The segmentation's settings (the perception nodes' `segmentation.*` parameters)."""

    # soil noise stays below, leaves are far above
    min_threshold: float = setting(
        30.0, "absolute floor of the ExG/2 threshold (0..255): soil never reaches it, leaves do", range=(0.0, 255.0)
    )
    min_contrast: float = setting(
        25.0, "min ExG/2 difference of the two Otsu classes for the image to hold any leaf", range=(0.0, 255.0)
    )
    # removes speckle
    open_kernel: int = setting(3, "opening kernel (0/1: off)", unit="px", range=(0, 31))
    # closes texture gaps along the edge
    close_kernel: int = setting(3, "closing kernel (0/1: off)", unit="px", range=(0, 31))
    # veins, specular spots
    fill_holes: bool = setting(True, "fill holes inside blobs")
    # needs open_kernel
    refine: bool = setting(True, "second threshold pass at the midpoint of the leaf and soil levels")
    # smaller blobs are noise
    min_area: float = setting(30.0, "smallest blob kept (at full resolution)", unit="px²", range=(0.0, 1e7))
    max_area_fraction: float = setting(1.0, "largest blob kept, fraction of the image", range=(0.001, 1.0))
    # coordinates are always reported at full resolution
    scale: int = setting(1, "segment at 1/scale resolution (1: full)", range=(1, 8))
    border_margin: int = setting(
        0,
        "a blob whose pixels come within this many px of the image edge touches the border",
        unit="px",
        range=(0, 100),
    )

    def __post_init__(self):
        if self.scale < 1 or int(self.scale) != self.scale:
            raise InvalidInputError(f"scale must be a positive integer, got {self.scale}")
        if not (0.0 < self.max_area_fraction <= 1.0):
            raise InvalidInputError(f"max_area_fraction must be in (0, 1], got {self.max_area_fraction}")
        if self.min_area < 0 or self.min_threshold < 0 or self.min_contrast < 0:
            raise InvalidInputError("min_area, min_threshold and min_contrast must be >= 0")


@dataclass(frozen=True)
class Blob:
    """One connected component. Coordinates in full-resolution pixels of the input image."""

    label: int  # label in Segmentation.labels
    area: float  # px² at full resolution
    bbox: tuple[int, int, int, int]  # x, y, w, h at the segmentation's resolution
    centroid: tuple[float, float]  # u, v at full resolution
    touches_border: bool  # comes within border_margin of the full image's edge
    touches_roi: bool = False  # touches a side of the ROI that lies inside the image: the blob is cut


@dataclass
class Segmentation:
    mask: np.ndarray  # uint8 0/255 at the segmentation's resolution (after morphology and area filtering)
    labels: np.ndarray  # int32 component labels at the segmentation's resolution
    blobs: list[Blob]
    threshold: float  # the ExG/2 threshold that was applied (inf when the image was declared empty)
    scale: int
    offset: tuple[int, int] = (0, 0)  # (u, v) of the segmented region's origin in the full image (ROI)
    image_size: tuple[int, int] = (0, 0)  # full image (width, height)

    def blob_mask(self, blob: Blob) -> tuple[np.ndarray, int, int]:
        """(mask of the blob inside its bbox at the segmentation's resolution, x0, y0 of that bbox there)."""
        x, y, w, h = blob.bbox
        sub = self.labels[y : y + h, x : x + w] == blob.label
        return sub, x, y

    def to_full(self, uv) -> np.ndarray:
        """Segmentation-resolution pixel coordinates -> full-image pixel coordinates (pixel centres align)."""
        uv = np.asarray(uv, dtype=float)
        s = float(self.scale)
        return (uv + 0.5) * s - 0.5 + np.asarray(self.offset, dtype=float)


def validate_rgb(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", None)
        raise InvalidInputError(f"expected an HxWx3 uint8 RGB image, got shape {shape} dtype {dtype}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InvalidInputError(f"empty image {image.shape}")


def excess_green(image: np.ndarray) -> np.ndarray:
    """ExG/2 = (2G − R − B)/2 of an RGB uint8 image, saturated to 0..255 (uint8)."""
    validate_rgb(image)
    r, g, b = cv2.split(image)
    return cv2.subtract(g, cv2.addWeighted(r, 0.5, b, 0.5, 0.0))  # saturating: negative ExG -> 0


def _kernel(size: int):
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)) if size and size > 1 else None


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    padded = np.zeros((h + 2, w + 2), np.uint8)
    padded[1:-1, 1:-1] = mask
    flood = padded.copy()
    ff_mask = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(flood, ff_mask, (0, 0), 255)
    holes = cv2.bitwise_not(flood)[1:-1, 1:-1]
    return cv2.bitwise_or(mask, holes)


def leaf_threshold(exg: np.ndarray, config: SegmentationConfig) -> float:
    """The guarded threshold on ExG/2, or +inf when the image holds no leaf.

    Start from max(Otsu, floor), then refine by iterated intermeans (Ridler-Calvard: t = midpoint of the two
    class means): Otsu drifts towards the soil when the leaf covers a small share of the image, and a
    threshold below the midpoint puts a blurred edge outside the true outline (area +6 % for a 50 px leaf at
    blur 1.5 px). The midpoint of the leaf and soil levels is where a symmetric blurred edge crosses the
    outline.
    """
    otsu, _ = cv2.threshold(exg, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    floor = float(config.min_threshold)
    t = max(float(otsu), floor)
    hist = cv2.calcHist([exg], [0], None, [256], [0, 256]).ravel()
    levels = np.arange(256, dtype=float)
    cum_n = np.cumsum(hist)
    cum_s = np.cumsum(hist * levels)
    total_n, total_s = cum_n[-1], cum_s[-1]
    mean_lo = mean_hi = 0.0
    for _ in range(20):
        i = int(np.floor(t))  # levels <= i are soil, > i leaf (cv2.THRESH_BINARY: value > t)
        n_lo, n_hi = cum_n[i], total_n - cum_n[i]
        if n_hi <= 0:
            return float("inf")
        if n_lo <= 0:
            return t
        mean_lo = cum_s[i] / n_lo
        mean_hi = (total_s - cum_s[i]) / n_hi
        t_new = max(floor, 0.5 * (mean_lo + mean_hi))
        if abs(t_new - t) < 0.25:
            t = t_new
            break
        t = t_new
    return t if mean_hi - mean_lo >= config.min_contrast else float("inf")


def segment(
    image: np.ndarray,
    config: SegmentationConfig | None = None,
    roi: tuple[int, int, int, int] | None = None,
) -> Segmentation:
    """Segment the leaves of an RGB image (optionally only inside roi = (x, y, w, h) in full-image pixels).

    Blob coordinates are in full-image pixels; `touches_border` refers to the full image's border, not the
    ROI's.
    """
    cfg = config or SegmentationConfig()
    validate_rgb(image)
    full_h, full_w = image.shape[:2]
    image, (ox, oy) = _roi_region(image, roi)
    s = int(cfg.scale)
    if s > 1:
        small = cv2.resize(image, (image.shape[1] // s, image.shape[0] // s), interpolation=cv2.INTER_AREA)
    else:
        small = image
    exg = excess_green(small)
    mask, t = _leaf_mask(exg, cfg)
    if mask is None:
        empty = np.zeros(exg.shape, np.uint8)
        return Segmentation(empty, empty.astype(np.int32), [], t, s, (ox, oy), (full_w, full_h))
    # Sides of the segmented region that lie inside the image (an ROI): a blob touching them is cut.
    cuts = (ox > 0, oy > 0, ox + image.shape[1] < full_w, oy + image.shape[0] < full_h)
    mask, labels, blobs = _components(mask, cfg, s, (ox, oy), (full_w, full_h), cuts)
    return Segmentation(mask, labels, blobs, t, s, (ox, oy), (full_w, full_h))


def _roi_region(image: np.ndarray, roi: tuple[int, int, int, int] | None) -> tuple[np.ndarray, tuple[int, int]]:
    """The part of the image inside roi = (x, y, w, h) (clipped to the image) and its origin (u, v)."""
    if roi is None:
        return image, (0, 0)
    full_h, full_w = image.shape[:2]
    x, y, w, h = (int(round(v)) for v in roi)
    x0, y0 = max(0, x), max(0, y)
    x1, y1 = min(full_w, x + w), min(full_h, y + h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise InvalidInputError(f"ROI {roi} does not overlap the {full_w}x{full_h} image")
    return image[y0:y1, x0:x1], (x0, y0)


def _leaf_mask(exg: np.ndarray, cfg: SegmentationConfig) -> tuple[np.ndarray | None, float]:
    """(uint8 0/255 leaf mask after the morphology, the threshold applied), or (None, inf): no leaf."""
    t = leaf_threshold(exg, cfg)
    if not np.isfinite(t):
        return None, t
    _, mask = cv2.threshold(exg, t, 255, cv2.THRESH_BINARY)
    k_open = _kernel(cfg.open_kernel)
    if k_open is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_open)
    if cfg.refine and k_open is not None:
        # Second pass at the midpoint of the leaf level (the opened mask: noise speckles are gone) and the
        # soil level: with a small leaf, soil noise above the floor outnumbers the leaf pixels and holds the
        # histogram's intermeans at the floor, which puts a blurred edge outside the outline.
        n_leaf = cv2.countNonZero(mask)
        if 0 < n_leaf < mask.size:
            leaf_level = cv2.mean(exg, mask)[0]
            soil_level = cv2.mean(exg, cv2.bitwise_not(mask))[0]
            if leaf_level - soil_level < cfg.min_contrast:
                return None, float("inf")
            t_mid = max(float(cfg.min_threshold), 0.5 * (leaf_level + soil_level))
            if abs(t_mid - t) >= 0.5:
                t = t_mid
                _, mask = cv2.threshold(exg, t, 255, cv2.THRESH_BINARY)
                mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_open)
    return _close_and_fill(mask, cfg), t


def _close_and_fill(mask: np.ndarray, cfg: SegmentationConfig) -> np.ndarray:
    k_close = _kernel(cfg.close_kernel)
    if k_close is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close)
    if cfg.fill_holes:
        mask = _fill_holes(mask)
    return mask


def _components(
    mask: np.ndarray,
    cfg: SegmentationConfig,
    s: int,
    offset: tuple[int, int],
    image_size: tuple[int, int],
    cuts: tuple[bool, bool, bool, bool],
) -> tuple[np.ndarray, np.ndarray, list[Blob]]:
    """(mask, labels, blobs) of the mask's connected components inside the area limits (mask and labels
    without the others). The mask is the region at `offset` of the full image (`image_size`) at 1/s resolution;
    `cuts`: which of its sides (left, top, right, bottom) lie inside the image."""
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    (ox, oy), (full_w, full_h) = offset, image_size
    seg_h, seg_w = mask.shape
    cut_left, cut_top, cut_right, cut_bottom = cuts
    area_scale = float(s * s)
    max_area = cfg.max_area_fraction * full_w * full_h
    blobs: list[Blob] = []
    m = cfg.border_margin
    keep = np.zeros(n, dtype=bool)
    for lbl in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[lbl])
        area_full = area * area_scale
        if area_full < cfg.min_area or area_full > max_area:
            continue
        keep[lbl] = True
        # An ROI side that is not the image's own edge cuts the blob: the caller must segment more.
        touches_roi = (
            (x <= 0 and cut_left)
            or (y <= 0 and cut_top)
            or (x + w >= seg_w and cut_right)
            or (y + h >= seg_h and cut_bottom)
        )
        # Border test in full-image pixels.
        fx0 = ox + x * s
        fy0 = oy + y * s
        fx1 = ox + (x + w) * s  # exclusive
        fy1 = oy + (y + h) * s
        touches = fx0 <= m or fy0 <= m or fx1 >= full_w - m or fy1 >= full_h - m
        c = (np.asarray(centroids[lbl]) + 0.5) * s - 0.5 + np.array([ox, oy], dtype=float)
        blobs.append(Blob(lbl, area_full, (x, y, w, h), (float(c[0]), float(c[1])), bool(touches), bool(touches_roi)))
    if len(blobs) < n - 1:
        keep_lut = np.where(keep, np.arange(n), 0).astype(np.int32)
        labels = keep_lut[labels]
        mask = np.where(labels > 0, 255, 0).astype(np.uint8)
    return mask, labels, blobs


def refine_blob_mask(image: np.ndarray, seg: Segmentation, blob: Blob, config: SegmentationConfig | None = None):
    """Full-resolution mask of a blob found at reduced resolution: the blob's bounding box (plus a margin) is
    thresholded again at full resolution with the same threshold and morphology, and the component that holds
    the coarse blob's centroid (else the largest) is kept. Returns (mask uint8 0/1, x0, y0) in full-image
    pixels.

    Thin parts (a leaf's pointed tip) that the reduced image averages away come back, at the cost of a few
    small ROIs instead of a full-resolution segmentation of the whole frame.
    """
    cfg = config or SegmentationConfig()
    s = seg.scale
    x, y, w, h = blob.bbox
    m = 2 * s
    fh, fw = image.shape[:2]
    x0 = max(0, seg.offset[0] + x * s - m)
    y0 = max(0, seg.offset[1] + y * s - m)
    x1 = min(fw, seg.offset[0] + (x + w) * s + m)
    y1 = min(fh, seg.offset[1] + (y + h) * s + m)
    exg = excess_green(np.ascontiguousarray(image[y0:y1, x0:x1]))
    _, mask = cv2.threshold(exg, seg.threshold, 255, cv2.THRESH_BINARY)
    k_open = _kernel(cfg.open_kernel)
    if k_open is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_open)
    mask = _close_and_fill(mask, cfg)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return None, x0, y0
    cu, cv = int(round(blob.centroid[0])) - x0, int(round(blob.centroid[1])) - y0
    lbl = 0
    if 0 <= cv < labels.shape[0] and 0 <= cu < labels.shape[1]:
        lbl = int(labels[cv, cu])
    if lbl == 0:
        lbl = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return (labels == lbl).astype(np.uint8), x0, y0
