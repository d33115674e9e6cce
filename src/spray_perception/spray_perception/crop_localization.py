"""Crop localization and platform-speed estimation from the scene camera (the paper's supporting method S1).
No rclpy.

1. Segment the crops (segmentation.segment).
2. For each blob that does not touch the image border, take its outer contour (pushed half a pixel outward, to
   where the true outline lies between the boundary pixel centres and the first background ones), back-project
   it onto the canopy plane z = canopy_height in base_link with the intrinsics and the extrinsics base_link ->
   scene_camera_optical, and take the area centroid of that plane polygon as the crop's position (exact for a
   flat horizontal leaf, no perspective bias) and twice the largest centroid-to-outline distance as its
   diameter (the paper's enclosing circle around the centroid).
3. Track the crops with stable ids: predict every track with the estimated platform velocity (crops are fixed
   on the ground, so in base_link they move at −v), greedy nearest-neighbour assignment inside a gate, new
   tracks for unassigned detections, tracks dropped after coasting for `tracking.coast_time`.
4. Platform velocity and travel from the soil (ground_flow.GroundOdometry: the ground's image motion, metric
   because its height is known). Without ground texture it falls back to windowed least squares over the
   recent observations of all tracks: p_ik = a_i − v·t_ik with one intercept a_i per track and a common v, one
   pass of outlier rejection (3 sigma by the MAD, e.g. a jolt).
5. Each crop's height from motion parallax: a leaf at height h, projected onto the canopy plane z0, appears to
   move k = (H − z0)/(H − h) times as far as the ground does (H: the camera's height). Regressing a track's
   projected positions against the platform's travel gives k, hence h = H − (H − z0)/k and the true position
   C + (p̂ − C)/k and diameter d̂/k (C: the camera centre). Until the track has seen `parallax.min_travel` of
   travel it stays on the canopy plane (k = 1). The plane alone puts a leaf 7 cm above it ~3 cm too far along
   the row and 7 cm too low; with the parallax both are within a few millimetres.
"""

from collections import deque
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.config import group, setting
from spray_core.errors import InvalidInputError, NoTargetError
from spray_core.moments import polygon_moments

from .ground_flow import GroundFlowConfig, GroundOdometry
from .segmentation import Segmentation, SegmentationConfig, refine_blob_mask, segment


def intersect_plane(
    camera: PinholeCamera, base_from_camera: np.ndarray, pixels: np.ndarray, plane_z: float
) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) points of their viewing rays on the horizontal plane z = plane_z (base_link).

    Rows whose ray does not hit the plane in front of the camera are NaN.
    """
    rays = camera.ray(pixels) @ base_from_camera[:3, :3].T
    origin = base_from_camera[:3, 3]
    dz = rays[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (plane_z - origin[2]) / dz
    bad = ~(np.abs(dz) > 1e-12) | ~(s > 0)
    pts = origin[None, :] + s[:, None] * rays
    pts[bad] = np.nan
    return pts


@dataclass(frozen=True)
class CropDetection:
    position: np.ndarray  # (x, y, z) on the canopy plane, base_link, m
    diameter: float  # enclosing-circle diameter, m
    pixel_centroid: tuple[float, float]
    area_px: float
    footprint: float  # ground size of one pixel at the crop, m (for the position uncertainty)


def detect_crops(
    image: np.ndarray,
    camera: PinholeCamera,
    base_from_camera: np.ndarray,
    canopy_height: float,
    seg_config: SegmentationConfig | None = None,
    refine_full_resolution: bool = True,
) -> tuple[list[CropDetection], Segmentation]:
    """Crops of one scene image (blobs touching the border are left out: their centroid is biased).

    With a reduced-resolution segmentation (seg_config.scale > 1) and `refine_full_resolution`, each blob's
    outline is taken from a full-resolution re-segmentation of its bounding box
    (segmentation.refine_blob_mask).
    """
    if image.shape[0] != camera.height or image.shape[1] != camera.width:
        raise InvalidInputError(
            f"image is {image.shape[1]}x{image.shape[0]} but camera_info says {camera.width}x{camera.height}"
        )
    seg = segment(image, seg_config)
    out: list[CropDetection] = []
    for blob in seg.blobs:
        if blob.touches_border:
            continue
        if seg.scale > 1 and refine_full_resolution:
            sub, x0, y0 = refine_blob_mask(image, seg, blob, seg_config)
            if sub is None:
                continue
            to_full, grow = (lambda c, _x=x0, _y=y0: c + np.array([_x, _y], float)), 0.5
        else:
            sub, x0, y0 = seg.blob_mask(blob)
            to_full, grow = (
                (lambda c, _x=x0, _y=y0: seg.to_full(c + np.array([_x, _y], float))),
                0.5 * seg.scale,
            )
        padded = cv2.copyMakeBorder(sub.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        contours, _ = cv2.findContours(padded, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            continue
        contour = max(contours, key=len).reshape(-1, 2).astype(float) - 1.0
        if len(contour) < 3:
            continue
        px = to_full(contour)
        c_img = np.asarray(blob.centroid)
        radial = px - c_img
        norm = np.linalg.norm(radial, axis=1, keepdims=True)
        px = px + grow * radial / np.maximum(norm, 1e-9)
        pts = intersect_plane(camera, base_from_camera, px, canopy_height)
        if not np.all(np.isfinite(pts)):
            continue  # part of the outline above the horizon: not on the canopy plane
        try:
            m = polygon_moments(pts[:, :2])
        except (NoTargetError, InvalidInputError):
            continue
        centre = np.array(m.centroid)
        diameter = 2.0 * float(np.max(np.linalg.norm(pts[:, :2] - centre, axis=1)))
        c_ray = intersect_plane(
            camera, base_from_camera, np.array([c_img, c_img + [1.0, 0.0]]), canopy_height
        )
        footprint = float(np.linalg.norm(c_ray[1] - c_ray[0])) if np.all(np.isfinite(c_ray)) else float("nan")
        out.append(
            CropDetection(
                np.array([centre[0], centre[1], canopy_height]), diameter, blob.centroid, blob.area, footprint
            )
        )
    return out, seg


@dataclass(frozen=True)
class CropTrackingConfig:
    """Tracking of the crops across frames (the scene localizer's `tracking.*` parameters)."""

    gate_m: float = setting(0.08, "max distance of a detection from a track's prediction", unit="m",
                            range=(0.001, 1.0))
    coast_time: float = setting(1.0, "time a track is kept (predicted) without detections", unit="s",
                                range=(0.0, 30.0))
    confirm_observations: int = setting(2, "observations before a track is published", range=(1, 100))
    # 1: raw detections (the prediction lags after a speed step)
    position_gain: float = setting(1.0, "weight of a detection against the prediction", range=(0.01, 1.0))
    history: int = 64  # observations kept per track
    diameter_median_of: int = 15


@dataclass(frozen=True)
class VelocityFitConfig:
    """The platform's velocity (the scene localizer's `velocity.*` parameters)."""

    window: float = setting(0.5, "time of track observations in the velocity fit", unit="s", range=(0.05, 10.0))
    min_span: float = setting(0.1, "time the fit's observations must span", unit="s", range=(0.0, 10.0))
    outlier_floor: float = setting(0.002, "residual floor of the outlier rejection", unit="m", range=(0.0, 1.0))
    # else from the crop tracks alone
    from_ground: bool = setting(True, "platform velocity and travel from the soil's image motion (false: from "
                                "the crop tracks)")


@dataclass(frozen=True)
class ParallaxConfig:
    """The crops' heights from motion parallax (the scene localizer's `parallax.*` parameters)."""

    min_travel: float = setting(0.06, "platform travel over a track before its height is estimated from "
                                "parallax", unit="m", range=(0.001, 10.0))
    travel: float = 0.4  # m: the height fit uses the observations of the last this much travel
    height_range: tuple = (-0.02, 0.45)  # m: parallax heights are clipped to this (a mismatch is no leaf height)


@dataclass(frozen=True)
class CropTrackerConfig:
    tracking: CropTrackingConfig = group(CropTrackingConfig)
    velocity: VelocityFitConfig = group(VelocityFitConfig)
    parallax: ParallaxConfig = group(ParallaxConfig)


@dataclass
class CropTrack:
    track_id: int
    position: np.ndarray  # (x, y, z) base_link at time `stamp`, on the canopy plane (`CropLocalizer.localized`
    # gives the parallax position; the results carry that)
    stamp: float  # time of `position` (predicted tracks: the last processed frame)
    last_seen: float
    observations: int
    position_stddev: float
    measurement_stddev: float
    diameters: deque = field(default_factory=deque)
    history: deque = field(default_factory=deque)  # (t, x, y, travel x, travel y) of the raw detections
    scale: float = 1.0  # k: its projected motion over the ground's (1: on the canopy plane, not yet estimated)

    @property
    def diameter(self) -> float:
        return float(np.median(self.diameters)) if self.diameters else float("nan")


@dataclass
class VelocityEstimate:
    velocity: np.ndarray  # (vx, vy) of the platform over the ground, base_link, m/s
    covariance: np.ndarray  # 2x2
    valid: bool
    samples: int


def fit_platform_velocity(
    tracks: list[CropTrack], t_now: float, cfg: CropTrackerConfig
) -> VelocityEstimate | None:
    """Common-slope least squares over the windowed track histories (see module doc); None when
    unobservable."""
    ts, xs, ys, groups = [], [], [], []
    for gi, tr in enumerate(tracks):
        h = [o for o in tr.history if o[0] >= t_now - cfg.velocity.window - 1e-9]
        if len(h) < 2:
            continue
        arr = np.asarray(h)
        ts.append(arr[:, 0])
        xs.append(arr[:, 1])
        ys.append(arr[:, 2])
        groups.append(np.full(len(arr), gi))
    if not ts:
        return None
    t = np.concatenate(ts)
    g = np.concatenate(groups)
    p = np.stack([np.concatenate(xs), np.concatenate(ys)], axis=1)
    keep = np.ones(len(t), bool)
    for _ in range(2):
        res = _common_slope(t, p, g, keep)
        if res is None:
            return None
        slope, resid, dt_c, sxx = res
        r = np.linalg.norm(resid, axis=1)
        sigma = 1.4826 * np.median(r[keep]) if keep.sum() > 2 else 0.0
        new_keep = keep & (r <= max(3.0 * sigma, cfg.velocity.outlier_floor))
        if new_keep.sum() == keep.sum():
            break
        keep = new_keep
    res = _common_slope(t, p, g, keep)
    if res is None:
        return None
    slope, resid, dt_c, sxx = res
    if np.ptp(t[keep]) < cfg.velocity.min_span:
        return None
    dof = max(1, int(keep.sum()) - len(np.unique(g[keep])) - 1)
    var = float((resid[keep] ** 2).sum(axis=0).mean() / dof)
    cov = np.eye(2) * var / sxx
    return VelocityEstimate(-slope, cov, True, int(keep.sum()))


def _common_slope(t, p, g, keep):
    tk, pk, gk = t[keep], p[keep], g[keep]
    if len(tk) < 3:
        return None
    groups = np.unique(gk)
    dt_c = np.empty_like(tk)
    dp_c = np.empty_like(pk)
    for gi in groups:
        sel = gk == gi
        dt_c[sel] = tk[sel] - tk[sel].mean()
        dp_c[sel] = pk[sel] - pk[sel].mean(axis=0)
    sxx = float(dt_c @ dt_c)
    if sxx <= 1e-12:
        return None
    slope = (dt_c @ dp_c) / sxx
    # Residuals for every sample (also the rejected ones), with each group's intercept from the kept samples.
    resid = np.zeros_like(p)
    for gi in np.unique(g):
        sel_all = g == gi
        sel = gk == gi
        if not np.any(sel):
            resid[sel_all] = np.inf
            continue
        a = pk[sel].mean(axis=0) - slope * tk[sel].mean()
        resid[sel_all] = p[sel_all] - (a + np.outer(t[sel_all], slope))
    return slope, resid, dt_c, sxx


@dataclass
class LocalizationResult:
    crops: list[CropTrack]  # confirmed tracks (seen now or coasting), positions at the frame's stamp
    detections: list[CropDetection]
    velocity: VelocityEstimate
    n_blobs: int


class CropLocalizer:
    """Stateful scene-camera pipeline: call `process(image, stamp)` per frame (stamp in seconds)."""

    def __init__(
        self,
        camera: PinholeCamera,
        base_from_camera: np.ndarray,
        canopy_height: float,
        seg_config: SegmentationConfig | None = None,
        config: CropTrackerConfig | None = None,
        refine_full_resolution: bool = True,
        flow_config: GroundFlowConfig | None = None,
    ):
        self.refine_full_resolution = bool(refine_full_resolution)
        T = np.asarray(base_from_camera, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidInputError("base_from_camera must be a finite 4x4 transform")
        if not np.isfinite(canopy_height):
            raise InvalidInputError("canopy_height must be finite")
        self.camera = camera
        self.base_from_camera = T
        self.canopy_height = float(canopy_height)
        self.seg_config = seg_config or SegmentationConfig()
        self.config = config or CropTrackerConfig()
        self.tracks: list[CropTrack] = []
        self._next_id = 1
        self._last_stamp: float | None = None
        self.velocity = VelocityEstimate(np.zeros(2), np.eye(2) * 1.0, False, 0)
        self.odometry = (GroundOdometry(camera, T, flow_config) if self.config.velocity.from_ground else None)
        H, z0 = T[2, 3], self.canopy_height
        lo, hi = self.config.parallax.height_range
        if not H > max(hi, z0):
            raise InvalidInputError(f"the scene camera ({H:.3f} m) must be above the canopy plane and heights")
        self._scale_range = ((H - z0) / (H - lo), (H - z0) / (H - hi))

    def set_camera(self, camera: PinholeCamera) -> None:
        self.camera = camera
        if self.odometry is not None:
            self.odometry.set_camera(camera, self.base_from_camera)

    def reset(self) -> None:
        self.tracks.clear()
        self._last_stamp = None
        self.velocity = VelocityEstimate(np.zeros(2), np.eye(2) * 1.0, False, 0)
        if self.odometry is not None:
            self.odometry.reset()

    def _fit_scale(self, tr: CropTrack) -> float:
        """k of the track: the Theil-Sen slope (median of the pairwise slopes, robust to a jolt or a partly hidden
        leaf at the far edge of the view) of its projected x against the platform's travel x (x̂ = a − k·G), over
        the observations of the last `parallax.travel` m, pairs at least a tenth of that apart."""
        cfg = self.config
        h = np.asarray(tr.history)
        if len(h) < 5 or h.shape[1] < 5:
            return tr.scale
        h = h[h[:, 3] >= h[-1, 3] - cfg.parallax.travel]
        if len(h) < 5 or np.ptp(h[:, 3]) < cfg.parallax.min_travel:
            return tr.scale
        i, j = np.triu_indices(len(h), 1)
        dg, dx = h[j, 3] - h[i, 3], h[j, 1] - h[i, 1]
        pairs = np.abs(dg) >= 0.1 * cfg.parallax.travel
        if pairs.sum() < 3:
            return tr.scale
        return float(np.clip(-np.median(dx[pairs] / dg[pairs]), *self._scale_range))

    def localized(self, tr: CropTrack) -> CropTrack:
        """The track with its position and diameters off the canopy plane, at its parallax height."""
        if tr.scale == 1.0:
            return tr
        C = self.base_from_camera[:3, 3]
        pos = C + (tr.position - C) / tr.scale  # tr.position is on the plane z0: this lands at z = h
        return replace(tr, position=pos, diameters=deque(d / tr.scale for d in tr.diameters),
                       position_stddev=tr.position_stddev / tr.scale)

    def process(self, image: np.ndarray, stamp: float) -> LocalizationResult:
        if not np.isfinite(stamp):
            raise InvalidInputError("stamp must be finite")
        if self._last_stamp is not None and stamp < self._last_stamp:
            # Time went backwards (simulation reset, replay): start over rather than predict with dt < 0.
            self.reset()
        detections, seg = detect_crops(
            image,
            self.camera,
            self.base_from_camera,
            self.canopy_height,
            self.seg_config,
            self.refine_full_resolution,
        )
        cfg = self.config
        travel_before = None if self.odometry is None else self.odometry.travel.copy()
        if self.odometry is not None:
            self.odometry.process(image, stamp)
        v = self.velocity.velocity  # the last estimate (zero before the first fit)
        # Predict every track to this stamp: crops are fixed on the ground, so they move at −v in base_link (on
        # the canopy plane, k times as far as the ground).
        for tr in self.tracks:
            dt = stamp - tr.stamp
            tr.position = tr.position.copy()
            if travel_before is not None and dt > 0:
                tr.position[:2] -= tr.scale * (self.odometry.travel - travel_before)
            else:
                tr.position[:2] -= tr.scale * v * dt
            tr.stamp = stamp
        travel = (np.zeros(2) if self.odometry is None else self.odometry.travel)
        # Greedy nearest-neighbour assignment inside the gate.
        pairs = []
        for ti, tr in enumerate(self.tracks):
            for di, det in enumerate(detections):
                d = float(np.linalg.norm(tr.position[:2] - det.position[:2]))
                if d <= cfg.tracking.gate_m:
                    pairs.append((d, ti, di))
        pairs.sort()
        used_t, used_d = set(), set()
        for _, ti, di in pairs:
            if ti in used_t or di in used_d:
                continue
            used_t.add(ti)
            used_d.add(di)
            tr, det = self.tracks[ti], detections[di]
            k = cfg.tracking.position_gain
            tr.position = (1.0 - k) * tr.position + k * det.position
            tr.last_seen = stamp
            tr.observations += 1
            tr.measurement_stddev = max(det.footprint, 1e-4)
            tr.diameters.append(det.diameter)
            tr.history.append((stamp, det.position[0], det.position[1], travel[0], travel[1]))
            tr.scale = self._fit_scale(tr)
        for di, det in enumerate(detections):
            if di in used_d:
                continue
            sd = max(det.footprint, 1e-4)
            tr = CropTrack(
                self._next_id,
                det.position.copy(),
                stamp,
                stamp,
                1,
                sd,
                sd,
                deque([det.diameter], maxlen=cfg.tracking.diameter_median_of),
                deque([(stamp, det.position[0], det.position[1], travel[0], travel[1])], maxlen=cfg.tracking.history),
            )
            self._next_id += 1
            self.tracks.append(tr)
        # Coasting tracks: uncertainty grows with the velocity's; drop them after coast_time.
        sigma_v = float(np.sqrt(max(np.trace(self.velocity.covariance) / 2.0, 0.0)))
        for tr in self.tracks:
            tr.position_stddev = float(np.hypot(tr.measurement_stddev, sigma_v * (stamp - tr.last_seen)))
        self.tracks = [tr for tr in self.tracks if stamp - tr.last_seen <= cfg.tracking.coast_time]
        ground_v = None if self.odometry is None else self.odometry.velocity
        if ground_v is not None:
            spread = np.asarray(self.odometry.velocities)
            var = float(np.var(spread, axis=0).mean()) / max(1, len(spread)) + 1e-8
            est = VelocityEstimate(ground_v, np.eye(2) * var, True, len(spread))
        else:
            est = fit_platform_velocity(self.tracks, stamp, cfg)
        if est is not None:
            self.velocity = est
        else:
            # Hold the last estimate; its uncertainty grows until crops are seen again.
            self.velocity = VelocityEstimate(
                self.velocity.velocity, self.velocity.covariance + np.eye(2) * 1e-4, False, 0
            )
        self._last_stamp = stamp
        confirmed = [self.localized(tr) for tr in self.tracks if tr.observations >= cfg.tracking.confirm_observations]
        return LocalizationResult(confirmed, detections, self.velocity, len(seg.blobs))
