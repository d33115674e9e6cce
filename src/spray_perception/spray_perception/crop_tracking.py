"""The crops tracked across scene frames with stable ids (the crop localizer's second step). No rclpy.

Predict every track with the platform's motion (crops are fixed on the ground, so in base_link they move at −v;
on the canopy plane, k times as far as the ground: parallax.py), greedy nearest-neighbour assignment inside a
gate, new tracks for unassigned detections, tracks dropped after coasting for `tracking.coast_time`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from spray_core.config import setting

from .crop_detection import CropDetection


@dataclass(frozen=True)
class CropTrackingConfig:
    """Tracking of the crops across frames (the scene localizer's `tracking.*` parameters)."""

    gate_m: float = setting(0.08, "max distance of a detection from a track's prediction", unit="m", range=(0.001, 1.0))
    coast_time: float = setting(1.0, "time a track is kept (predicted) without detections", unit="s", range=(0.0, 30.0))
    confirm_observations: int = setting(2, "observations before a track is published", range=(1, 100))
    # 1: raw detections (the prediction lags after a speed step)
    position_gain: float = setting(1.0, "weight of a detection against the prediction", range=(0.01, 1.0))
    history: int = 64  # observations kept per track
    diameter_median_of: int = 15


@dataclass
class CropTrack:
    track_id: int
    position: np.ndarray  # (x, y, z) base_link at time `stamp`, on the canopy plane (`MotionParallax.localized`
    # gives the parallax position; the localizer's results carry that)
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


class CropTracker:
    """The tracks: `predict` them to a frame's stamp, then `update` them with its detections."""

    def __init__(self, config: CropTrackingConfig | None = None):
        self.config = config or CropTrackingConfig()
        self.tracks: list[CropTrack] = []
        self._next_id = 1

    def reset(self) -> None:
        """Drop every track (ids keep counting up)."""
        self.tracks.clear()

    def predict(self, stamp: float, ground_shift: np.ndarray | None, velocity: np.ndarray) -> None:
        """Move every track to `stamp`: by −k times the ground's measured displacement since the last frame
        (`ground_shift`, the platform's travel), else by −k·v·dt with the platform velocity `velocity`."""
        for tr in self.tracks:
            dt = stamp - tr.stamp
            tr.position = tr.position.copy()
            if ground_shift is not None and dt > 0:
                tr.position[:2] -= tr.scale * ground_shift
            else:
                tr.position[:2] -= tr.scale * velocity * dt
            tr.stamp = stamp

    def update(
        self, detections: list[CropDetection], stamp: float, travel: np.ndarray, velocity_stddev: float
    ) -> list[CropTrack]:
        """Assign the frame's detections to the (predicted) tracks, start tracks for the others and drop those
        that coasted too long; `travel` (the platform's, for the parallax) goes into the histories. Returns the
        tracks that got a detection."""
        matched = self._assign(detections, stamp, travel)
        for di, det in enumerate(detections):
            if di not in matched:
                self._start(det, stamp, travel)
        # Coasting tracks: uncertainty grows with the velocity's; drop them after coast_time.
        for tr in self.tracks:
            tr.position_stddev = float(np.hypot(tr.measurement_stddev, velocity_stddev * (stamp - tr.last_seen)))
        self.tracks = [tr for tr in self.tracks if stamp - tr.last_seen <= self.config.coast_time]
        return list(matched.values())

    def confirmed(self) -> list[CropTrack]:
        """The tracks seen often enough to be published (seen now or coasting)."""
        return [tr for tr in self.tracks if tr.observations >= self.config.confirm_observations]

    def _assign(self, detections: list[CropDetection], stamp: float, travel: np.ndarray) -> dict[int, CropTrack]:
        """Greedy nearest-neighbour assignment inside the gate: {detection index: its track}."""
        cfg = self.config
        pairs = []
        for ti, tr in enumerate(self.tracks):
            for di, det in enumerate(detections):
                d = float(np.linalg.norm(tr.position[:2] - det.position[:2]))
                if d <= cfg.gate_m:
                    pairs.append((d, ti, di))
        pairs.sort()
        used_t: set[int] = set()
        matched: dict[int, CropTrack] = {}
        for _, ti, di in pairs:
            if ti in used_t or di in matched:
                continue
            used_t.add(ti)
            tr, det = self.tracks[ti], detections[di]
            k = cfg.position_gain
            tr.position = (1.0 - k) * tr.position + k * det.position
            tr.last_seen = stamp
            tr.observations += 1
            tr.measurement_stddev = max(det.footprint, 1e-4)
            tr.diameters.append(det.diameter)
            tr.history.append((stamp, det.position[0], det.position[1], travel[0], travel[1]))
            matched[di] = tr
        return matched

    def _start(self, det: CropDetection, stamp: float, travel: np.ndarray) -> None:
        cfg = self.config
        sd = max(det.footprint, 1e-4)
        tr = CropTrack(
            self._next_id,
            det.position.copy(),
            stamp,
            stamp,
            1,
            sd,
            sd,
            deque([det.diameter], maxlen=cfg.diameter_median_of),
            deque([(stamp, det.position[0], det.position[1], travel[0], travel[1])], maxlen=cfg.history),
        )
        self._next_id += 1
        self.tracks.append(tr)
