"""Each crop's height from motion parallax (the crop localizer's last step). No rclpy.

A leaf at height h, projected onto the canopy plane z0, appears to move k = (H − z0)/(H − h) times as far as the
ground does (H: the camera's height). Regressing a track's projected positions against the platform's travel
gives k, hence h = H − (H − z0)/k and the true position C + (p̂ − C)/k and diameter d̂/k (C: the camera centre).
Until the track has seen `parallax.min_travel` of travel it stays on the canopy plane (k = 1). The plane alone
puts a leaf 7 cm above it ~3 cm too far along the row and 7 cm too low; with the parallax both are within a few
millimetres.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from spray_core.config import setting
from spray_core.errors import InvalidInputError

from .crop_tracking import CropTrack


@dataclass(frozen=True)
class ParallaxConfig:
    """The crops' heights from motion parallax (the scene localizer's `parallax.*` parameters)."""

    min_travel: float = setting(
        0.06, "platform travel over a track before its height is estimated from parallax", unit="m", range=(0.001, 10.0)
    )
    travel: float = 0.4  # m: the height fit uses the observations of the last this much travel
    height_range: tuple = (-0.02, 0.45)  # m: parallax heights are clipped to this (a mismatch is no leaf height)


class MotionParallax:
    """The parallax of a scene camera mounted at `base_from_camera` over the canopy plane z = canopy_height."""

    def __init__(self, base_from_camera: np.ndarray, canopy_height: float, config: ParallaxConfig | None = None):
        self.config = config or ParallaxConfig()
        self.camera_centre = np.asarray(base_from_camera, dtype=float)[:3, 3]
        H, z0 = self.camera_centre[2], float(canopy_height)
        lo, hi = self.config.height_range
        if not H > max(hi, z0):
            raise InvalidInputError(f"the scene camera ({H:.3f} m) must be above the canopy plane and heights")
        self._scale_range = ((H - z0) / (H - lo), (H - z0) / (H - hi))

    def fit_scale(self, tr: CropTrack) -> float:
        """k of the track: the Theil-Sen slope (median of the pairwise slopes, robust to a jolt or a partly hidden
        leaf at the far edge of the view) of its projected x against the platform's travel x (x̂ = a − k·G), over
        the observations of the last `parallax.travel` m, pairs at least a tenth of that apart."""
        cfg = self.config
        h = np.asarray(tr.history)
        if len(h) < 5 or h.shape[1] < 5:
            return tr.scale
        h = h[h[:, 3] >= h[-1, 3] - cfg.travel]
        if len(h) < 5 or np.ptp(h[:, 3]) < cfg.min_travel:
            return tr.scale
        i, j = np.triu_indices(len(h), 1)
        dg, dx = h[j, 3] - h[i, 3], h[j, 1] - h[i, 1]
        pairs = np.abs(dg) >= 0.1 * cfg.travel
        if pairs.sum() < 3:
            return tr.scale
        return float(np.clip(-np.median(dx[pairs] / dg[pairs]), *self._scale_range))

    def localized(self, tr: CropTrack) -> CropTrack:
        """The track with its position and diameters off the canopy plane, at its parallax height."""
        if tr.scale == 1.0:
            return tr
        C = self.camera_centre
        pos = C + (tr.position - C) / tr.scale  # tr.position is on the plane z0: this lands at z = h
        return replace(
            tr,
            position=pos,
            diameters=deque(d / tr.scale for d in tr.diameters),
            position_stddev=tr.position_stddev / tr.scale,
        )
