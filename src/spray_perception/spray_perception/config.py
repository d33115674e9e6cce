"""The perception nodes' configurations (no rclpy): the moment extractor's (segmentation and target tracking)
and the scene localizer's (segmentation, crop tracking, platform velocity, parallax, the canopy plane and the
robot geometry). The nodes declare their ROS parameters from them (`spray_core.ros.params.declare_config`); the
closed loop builds them from the shipped graph and makes the same cores (`tracker`, `localizer`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.config import group, setting
from spray_core.robot import RobotGeometry

from .blob_tracking import TargetTracker, TrackerConfig
from .crop_localization import CropLocalizer, CropTrackerConfig
from .segmentation import SegmentationConfig

IMAGE_TRANSPORTS = ("raw", "compressed")
_TRANSPORT_HELP = (
    "raw: sensor_msgs/Image on the image topic; compressed: CompressedImage (jpeg, png) on <image>/compressed"
)


@dataclass(frozen=True)
class MomentExtractorConfig:
    image_transport: str = setting("raw", _TRANSPORT_HELP, choices=IMAGE_TRANSPORTS)
    segmentation: SegmentationConfig = group(SegmentationConfig)
    # the ROI is on in the node (scripts/bench_perception.py)
    tracking: TrackerConfig = group(TrackerConfig, defaults={"use_roi": True})

    def tracker(self) -> TargetTracker:
        return TargetTracker(self.segmentation, self.tracking)


@dataclass(frozen=True)
class SceneLocalizerConfig:
    image_transport: str = setting("raw", _TRANSPORT_HELP, choices=IMAGE_TRANSPORTS)
    # half resolution: about 2x faster, crop positions still well under 10 mm
    segmentation: SegmentationConfig = group(SegmentationConfig, defaults={"scale": 2, "min_area": 80.0})
    canopy_height: float = setting(
        0.125, "height of the canopy plane above the ground (base_link z)", unit="m", range=(-1.0, 3.0)
    )
    # the one place the simulator and the planner read the robot's mounting from too
    robot_geometry: str = setting("", "robot.yaml with the scene camera's mounting ('': spray_core's)")
    localization: CropTrackerConfig = group(CropTrackerConfig, prefix="")  # tracking.*, velocity.*, parallax.*

    def base_from_camera(self) -> np.ndarray:
        """base_link -> scene_camera_optical from the robot's geometry file."""
        return RobotGeometry.load(self.robot_geometry or None).base_from_scene_camera

    def localizer(self, camera: PinholeCamera) -> CropLocalizer:
        return CropLocalizer(camera, self.base_from_camera(), self.canopy_height, self.segmentation, self.localization)
