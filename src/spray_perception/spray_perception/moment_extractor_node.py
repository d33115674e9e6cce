"""Moment extractor node: /hand_camera/image_raw -> spray_interfaces/MomentFeatures on /perception/features.

One message per image, with the image's header (stamp and frame kept end to end), including the explicit
STATUS_NO_TARGET (also for an image that was rejected as malformed, so a lockstep simulator waiting for this
topic is answered; /diagnostics says why) and STATUS_TOUCHES_BORDER. The logic is in blob_tracking.py.
Images raw (rgb8, bgr8, yuv422, bayer) or, with `image_transport: compressed`, on /hand_camera/image_raw/compressed;
a camera_info with distortion makes the intake rectify them first (node_common.CameraIntake).
"""

from __future__ import annotations

import sys
import time

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo

from spray_core.config import to_values
from spray_core.features import STATUS_NO_TARGET
from spray_core.ros import qos, topics
from spray_core.ros.conversions import RawImage
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import MomentFeatures as MomentFeaturesMsg

from .blob_tracking import TargetResult
from .config import MomentExtractorConfig
from .node_common import CameraIntake, DiagnosticsReporter

NODE_NAME = "moment_extractor"


class MomentExtractorNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, MomentExtractorConfig)
        self.p = Params(to_values(self.config))  # the same values by parameter name
        self.intake = CameraIntake(
            self, "hand camera", topics.HAND_IMAGE, topics.HAND_INFO, transport=self.config.image_transport
        )
        self.diag = DiagnosticsReporter(self, "features", publisher=self.intake.publisher)
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        self.tracker = self.config.tracker()
        self.pub = self.create_publisher(MomentFeaturesMsg, topics.FEATURES, qos.COMMAND_QOS)
        self.create_subscription(CameraInfo, topics.HAND_INFO, self.intake.on_info, qos.SENSOR_QOS)
        self.intake.subscribe_images(self.on_image, qos.LATEST_QOS)
        self.frames = 0
        self._warned_no_info = False
        self.get_logger().info(f"moment extractor: {self.intake.image_topic} -> {topics.FEATURES}")

    def on_image(self, msg: RawImage) -> None:
        t0 = time.perf_counter()
        image = self.intake.read_image(msg)
        if image is None or not self.intake.check_size(image):
            self._publish(msg, TargetResult(STATUS_NO_TARGET, 0), msg.width, msg.height, t0)
            return
        if self.intake.camera is None:
            # Features are in pixels and need no intrinsics, but the planner will: say it is missing.
            self.intake.diag_info.warn(f"no camera_info received yet on {topics.HAND_INFO} (no intrinsics)")
        try:
            result = self.tracker.process(image)
        except ValueError as exc:  # core errors are ValueErrors: report, answer the frame, keep running
            self.diag.error(f"feature extraction failed: {exc}")
            result = TargetResult(STATUS_NO_TARGET, 0)
        h, w = image.shape[:2]
        dt = self._publish(msg, result, w, h, t0)
        self.frames += 1
        self.diag.ok(
            "running",
            frames=self.frames,
            status=result.status,
            blob_id=result.blob_id,
            blobs=result.n_blobs,
            processing_ms=dt * 1e3,
        )

    def _publish(self, src: RawImage, result: TargetResult, width: int, height: int, t0: float) -> float:
        out = MomentFeaturesMsg()
        out.header = src.header
        out.status = int(result.status)
        out.image_width = int(width)
        out.image_height = int(height)
        out.blob_id = int(result.blob_id)
        if result.features is not None and result.moments is not None:
            f, m = result.features, result.moments
            out.xg, out.yg, out.size = f.xg, f.yg, f.size
            out.area, out.orientation = f.area, f.orientation
            out.mu20, out.mu11, out.mu02 = float(m.mu20), float(m.mu11), float(m.mu02)
            out.enclosing_diameter = float(result.enclosing_diameter)
        dt = time.perf_counter() - t0
        out.processing_time = dt
        self.pub.publish(out)
        return dt


def main(args=None) -> int:
    return spin_node(MomentExtractorNode, args, config=MomentExtractorConfig)


if __name__ == "__main__":
    sys.exit(main())
