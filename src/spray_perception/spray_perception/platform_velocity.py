"""The platform's velocity over the ground and its travel, seen by the scene camera (the crop localizer's third
step). No rclpy.

From the soil (ground_flow.GroundOdometry: the ground's image motion, metric because its height is known), the
velocity's covariance from the spread of its recent measurements. Without ground texture (`velocity.from_ground`
false) it falls back to windowed least squares over the recent observations of all crop tracks:
p_ik = a_i − v·t_ik with one intercept a_i per track and a common v, one pass of outlier rejection (3 sigma by the
MAD, e.g. a jolt). When neither is observable the last estimate is held, marked invalid, its uncertainty growing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.config import setting

from .crop_tracking import CropTrack
from .ground_flow import GroundFlowConfig, GroundOdometry


@dataclass(frozen=True)
class VelocityFitConfig:
    """The platform's velocity (the scene localizer's `velocity.*` parameters)."""

    window: float = setting(0.5, "time of track observations in the velocity fit", unit="s", range=(0.05, 10.0))
    min_span: float = setting(0.1, "time the fit's observations must span", unit="s", range=(0.0, 10.0))
    outlier_floor: float = setting(0.002, "residual floor of the outlier rejection", unit="m", range=(0.0, 1.0))
    # else from the crop tracks alone
    from_ground: bool = setting(
        True, "platform velocity and travel from the soil's image motion (false: from the crop tracks)"
    )


@dataclass
class VelocityEstimate:
    velocity: np.ndarray  # (vx, vy) of the platform over the ground, base_link, m/s
    covariance: np.ndarray  # 2x2
    valid: bool
    samples: int

    @property
    def stddev(self) -> float:
        """The standard deviation of one velocity component (the mean of the two variances), m/s."""
        return float(np.sqrt(max(np.trace(self.covariance) / 2.0, 0.0)))


def _unknown_velocity() -> VelocityEstimate:
    return VelocityEstimate(np.zeros(2), np.eye(2) * 1.0, False, 0)


class PlatformVelocity:
    """Call `measure(image, stamp)` per scene frame (the ground's displacement), track the crops, then
    `update(tracks, stamp)`; `estimate` and `travel` are then up to date."""

    def __init__(
        self,
        camera: PinholeCamera,
        base_from_camera: np.ndarray,
        config: VelocityFitConfig | None = None,
        flow_config: GroundFlowConfig | None = None,
    ):
        self.config = config or VelocityFitConfig()
        self.odometry = GroundOdometry(camera, base_from_camera, flow_config) if self.config.from_ground else None
        self.estimate = _unknown_velocity()

    def set_camera(self, camera: PinholeCamera, base_from_camera: np.ndarray) -> None:
        if self.odometry is not None:
            self.odometry.set_camera(camera, base_from_camera)

    def reset(self) -> None:
        self.estimate = _unknown_velocity()
        if self.odometry is not None:
            self.odometry.reset()

    @property
    def travel(self) -> np.ndarray:
        """The platform's travel (x, y) in base_link since the start, m (zero without the ground odometry)."""
        return np.zeros(2) if self.odometry is None else self.odometry.travel

    def measure(self, image: np.ndarray, stamp: float) -> np.ndarray | None:
        """The platform's travel since the previous frame from the soil, or None without the ground odometry."""
        if self.odometry is None:
            return None
        travel_before = self.odometry.travel.copy()
        self.odometry.process(image, stamp)
        return self.odometry.travel - travel_before

    def update(self, tracks: list[CropTrack], stamp: float) -> VelocityEstimate:
        """The new estimate: from the ground odometry, else from the crop tracks (a fit over their histories)."""
        ground_v = None if self.odometry is None else self.odometry.velocity
        if ground_v is not None:
            spread = np.asarray(self.odometry.velocities)
            var = float(np.var(spread, axis=0).mean()) / max(1, len(spread)) + 1e-8
            est = VelocityEstimate(ground_v, np.eye(2) * var, True, len(spread))
        else:
            est = fit_platform_velocity(tracks, stamp, self.config)
        if est is not None:
            self.estimate = est
        else:
            # Hold the last estimate; its uncertainty grows until crops are seen again.
            self.estimate = VelocityEstimate(
                self.estimate.velocity, self.estimate.covariance + np.eye(2) * 1e-4, False, 0
            )
        return self.estimate


def fit_platform_velocity(tracks: list[CropTrack], t_now: float, config: VelocityFitConfig) -> VelocityEstimate | None:
    """Common-slope least squares over the windowed track histories (see module doc); None when
    unobservable."""
    ts, xs, ys, groups = [], [], [], []
    for gi, tr in enumerate(tracks):
        h = [o for o in tr.history if o[0] >= t_now - config.window - 1e-9]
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
        new_keep = keep & (r <= max(3.0 * sigma, config.outlier_floor))
        if new_keep.sum() == keep.sum():
            break
        keep = new_keep
    res = _common_slope(t, p, g, keep)
    if res is None:
        return None
    slope, resid, dt_c, sxx = res
    if np.ptp(t[keep]) < config.min_span:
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
