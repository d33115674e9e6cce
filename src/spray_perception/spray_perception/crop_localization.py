"""Crop localization and platform-speed estimation from the scene camera (the paper's supporting method S1).
No rclpy.

`CropLocalizer` runs its steps on each scene frame, each in a module of its own:
1. detection (crop_detection.py): the crops of the image, segmented and back-projected onto the canopy plane
   z = canopy_height (base_link), with their positions and enclosing-circle diameters;
2. platform travel (platform_velocity.py, from the soil's image motion: ground_flow.py) since the last frame;
3. tracking (crop_tracking.py): the tracks predicted with the platform's motion, then associated with the
   detections (stable ids), new ones started, stale ones dropped;
4. parallax (parallax.py): each updated track's height from its motion against the platform's travel;
5. platform velocity (platform_velocity.py): from the soil, else from the crop tracks.
The results carry the confirmed tracks at their parallax heights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.config import group
from spray_core.errors import InvalidInputError

from .crop_detection import CropDetection, detect_crops
from .crop_tracking import CropTrack, CropTracker, CropTrackingConfig
from .ground_flow import GroundFlowConfig
from .parallax import MotionParallax, ParallaxConfig
from .platform_velocity import PlatformVelocity, VelocityEstimate, VelocityFitConfig
from .segmentation import SegmentationConfig


@dataclass(frozen=True)
class CropTrackerConfig:
    tracking: CropTrackingConfig = group(CropTrackingConfig)
    velocity: VelocityFitConfig = group(VelocityFitConfig)
    parallax: ParallaxConfig = group(ParallaxConfig)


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
        self.tracker = CropTracker(self.config.tracking)
        self.motion = PlatformVelocity(camera, T, self.config.velocity, flow_config)
        self.parallax = MotionParallax(T, self.canopy_height, self.config.parallax)
        self._last_stamp: float | None = None

    @property
    def tracks(self) -> list[CropTrack]:
        return self.tracker.tracks

    def set_camera(self, camera: PinholeCamera) -> None:
        self.camera = camera
        self.motion.set_camera(camera, self.base_from_camera)

    def reset(self) -> None:
        self.tracker.reset()
        self._last_stamp = None
        self.motion.reset()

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
        ground_shift = self.motion.measure(image, stamp)
        last = self.motion.estimate  # the last estimate (zero before the first fit) predicts the tracks
        self.tracker.predict(stamp, ground_shift, last.velocity)
        for tr in self.tracker.update(detections, stamp, self.motion.travel, last.stddev):
            tr.scale = self.parallax.fit_scale(tr)
        velocity = self.motion.update(self.tracker.tracks, stamp)
        self._last_stamp = stamp
        confirmed = [self.parallax.localized(tr) for tr in self.tracker.confirmed()]
        return LocalizationResult(confirmed, detections, velocity, len(seg.blobs))
