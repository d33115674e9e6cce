"""The moment extractor's logic: segment, pick the target blob with frame-to-frame continuity, flag blobs that
touch the image border, and compute the paper's features with spray_core.moments. No rclpy.

Continuity rule
---------------
While a target is tracked, the candidate blobs are those whose centroid lies within ``gate_px`` of the
predicted centroid (last centroid + last per-frame displacement) and whose area is within a factor
``max_area_ratio`` of the last area; the one with the lowest cost distance/gate + |ln(area
ratio)|/ln(max_area_ratio) keeps the blob id. A blob that touched the image border may grow by any factor: it
is a leaf coming into view, whose visible part grows with each frame (at 0.275 m/s a leaf sweeps in at ~40 px
per frame and its area more than doubles per frame while it crosses the border). When no candidate passes for
more than ``max_missed`` frames, or on the first frame, the target is (re)acquired with a new id: the blob with
the highest score area · (1 − 0.5 · r/r_max) (r: distance of the centroid from the image centre, r_max: half
the diagonal), preferring blobs that do not touch the border.
"""

from dataclasses import dataclass, field
from math import comb

import numpy as np

from spray_core.config import setting
from spray_core.features import STATUS_NO_TARGET, STATUS_OK, STATUS_TOUCHES_BORDER, FeatureStatus
from spray_core.moments import (
    SIZE_GAIN_K,
    ImageMoments,
    MomentFeatures,
    enclosing_diameter_from_mask,
    features_from_moments,
    moments_from_mask,
)

from .segmentation import Blob, Segmentation, SegmentationConfig, segment


@dataclass(frozen=True)
class TrackerConfig:
    """The target tracker's settings (the moment extractor's `tracking.*` parameters)."""

    # from the predicted target centroid (jolts included)
    gate_px: float = setting(
        80.0, "max centroid jump of the tracked blob between frames", unit="px", range=(1.0, 2000.0)
    )
    max_area_ratio: float = setting(2.0, "max area change factor of the same blob between frames", range=(1.01, 100.0))
    max_missed: int = setting(3, "frames without a matching blob before the target is re-acquired", range=(0, 1000))
    use_roi: bool = setting(False, "segment only around the last target (the full frame when it is lost)")
    # 0 disables the ROI
    roi_margin_px: float = setting(
        60.0, "ROI margin around the last target's bounding box", unit="px", range=(1.0, 2000.0)
    )
    k: float = SIZE_GAIN_K


@dataclass
class TargetResult:
    status: FeatureStatus
    blob_id: int  # 0 when there is no target
    features: MomentFeatures | None = None
    moments: ImageMoments | None = None  # about the full image's pixel origin
    blob: Blob | None = None
    n_blobs: int = 0
    used_roi: bool = False
    enclosing_diameter: float = 0.0  # px, 2 × the largest distance of the outline from the centroid (the leaf's d)


def shift_moments(m: ImageMoments, dx: float, dy: float) -> ImageMoments:
    """Raw moments of the same region after translating the pixel origin by (−dx, −dy): x' = x + dx, y' = y +
    dy."""
    out = {}
    for p in range(4):
        for q in range(4 - p):
            total = 0.0
            for i in range(p + 1):
                for j in range(q + 1):
                    total += comb(p, i) * comb(q, j) * dx ** (p - i) * dy ** (q - j) * m.raw(i, j)
            out[f"m{p}{q}"] = total
    return ImageMoments(**out)


def blob_moments(seg: Segmentation, blob: Blob) -> ImageMoments:
    """Pixel moments of one blob in full-image pixel coordinates (scaled up when segmented at reduced
    size)."""
    sub, x0, y0 = seg.blob_mask(blob)
    m = moments_from_mask(sub)
    s = float(seg.scale)
    if s == 1.0:
        return shift_moments(m, x0 + seg.offset[0], y0 + seg.offset[1])
    # Reduced resolution: local segmentation coords -> full coords x_f = s*(x + x0 + 0.5) - 0.5 + ox.
    m = shift_moments(m, x0 + 0.5, y0 + 0.5)
    scaled = {}
    for p in range(4):
        for q in range(4 - p):
            scaled[f"m{p}{q}"] = m.raw(p, q) * s ** (p + q + 2)  # each pixel covers s² full pixels
    m = ImageMoments(**scaled)
    return shift_moments(m, -0.5 + seg.offset[0], -0.5 + seg.offset[1])


@dataclass
class _TrackState:
    blob_id: int
    centroid: np.ndarray
    velocity: np.ndarray
    area: float
    bbox_full: tuple[int, int, int, int]
    missed: int = 0
    at_border: bool = False  # cut by the image border: only part of the leaf was seen


@dataclass
class TargetTracker:
    """Stateful target selection across frames. Call `process(image)` once per frame."""

    seg_config: SegmentationConfig = field(default_factory=SegmentationConfig)
    config: TrackerConfig = field(default_factory=TrackerConfig)
    use_roi: bool | None = None  # None: config.use_roi
    _state: _TrackState | None = None
    _next_id: int = 1

    def __post_init__(self):
        if self.use_roi is None:
            self.use_roi = self.config.use_roi

    def reset(self) -> None:
        self._state = None

    @property
    def current_id(self) -> int:
        return self._state.blob_id if self._state else 0

    def process(self, image: np.ndarray) -> TargetResult:
        h, w = image.shape[:2]
        used_roi = False
        seg = None
        if self.use_roi and self._state is not None and self._state.missed == 0 and self.config.roi_margin_px > 0:
            x, y, bw, bh = self._state.bbox_full
            m = self.config.roi_margin_px + float(np.linalg.norm(self._state.velocity))
            roi = (int(x - m), int(y - m), int(bw + 2 * m), int(bh + 2 * m))
            seg = segment(image, self.seg_config, roi=roi)
            used_roi = True
            target = self._match(seg.blobs)
            # The ROI must hold the whole blob, else fall back to the full frame.
            if target is None or target.touches_roi:
                seg, used_roi = None, False
        if seg is None:
            seg = segment(image, self.seg_config)
        result = self.update(seg, (w, h))
        result.used_roi = used_roi
        return result

    def _predicted(self) -> np.ndarray:
        st = self._state
        return st.centroid + st.velocity * (1 + st.missed)

    def _match(self, blobs: list[Blob]) -> Blob | None:
        if self._state is None or not blobs:
            return None
        pred = self._predicted()
        best, best_cost = None, np.inf
        log_r = np.log(self.config.max_area_ratio)
        for b in blobs:
            d = float(np.linalg.norm(np.asarray(b.centroid) - pred))
            ratio = abs(np.log(b.area / self._state.area))
            if self._state.at_border and b.area > self._state.area:
                ratio = 0.0  # more of a leaf that was cut by the border
            if d > self.config.gate_px or ratio > log_r:
                continue
            cost = d / self.config.gate_px + ratio / log_r
            if cost < best_cost:
                best, best_cost = b, cost
        return best

    @staticmethod
    def _acquire(blobs: list[Blob], size: tuple[int, int]) -> Blob | None:
        if not blobs:
            return None
        w, h = size
        centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        r_max = 0.5 * float(np.hypot(w, h))

        def score(b: Blob):
            r = float(np.linalg.norm(np.asarray(b.centroid) - centre))
            return (not b.touches_border, b.area * (1.0 - 0.5 * r / r_max))

        return max(blobs, key=score)

    def update(self, seg: Segmentation, image_size: tuple[int, int]) -> TargetResult:
        """Select the target among the blobs of `seg` and compute its features."""
        blob = self._match(seg.blobs)
        if blob is not None:
            return self._commit(seg, blob, new=False)
        if self._state is not None:
            # The tracked blob is gone (occluded, jolted out of view, lost by the segmentation): wait for it
            # up to max_missed frames rather than jump to another leaf that may just be passing by.
            self._state.missed += 1
            if self._state.missed <= self.config.max_missed:
                return TargetResult(STATUS_NO_TARGET, 0, n_blobs=len(seg.blobs))
            self._state = None
        blob = self._acquire(seg.blobs, image_size)
        if blob is None:
            return TargetResult(STATUS_NO_TARGET, 0, n_blobs=0)
        return self._commit(seg, blob, new=True)

    def _commit(self, seg: Segmentation, blob: Blob, new: bool) -> TargetResult:
        moments = blob_moments(seg, blob)
        features = features_from_moments(moments, self.config.k)
        c = np.array([features.xg, features.yg])
        s = seg.scale
        x, y, bw, bh = blob.bbox
        bbox_full = (seg.offset[0] + x * s, seg.offset[1] + y * s, bw * s, bh * s)
        if new or self._state is None:
            blob_id = self._next_id
            self._next_id += 1
            self._state = _TrackState(blob_id, c, np.zeros(2), features.area, bbox_full)
        else:
            st = self._state
            st.velocity = (c - st.centroid) / (1 + st.missed)
            st.centroid, st.area, st.bbox_full, st.missed = c, features.area, bbox_full, 0
        self._state.at_border = bool(blob.touches_border)
        status = STATUS_TOUCHES_BORDER if blob.touches_border else STATUS_OK
        sub, bx, by = seg.blob_mask(blob)
        d_px = enclosing_diameter_from_mask(sub, c, offset=np.array([bx, by]) * s + np.asarray(seg.offset), scale=s)
        return TargetResult(
            status, self._state.blob_id, features, moments, blob, len(seg.blobs), enclosing_diameter=d_px
        )
