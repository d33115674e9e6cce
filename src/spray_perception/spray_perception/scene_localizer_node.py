"""Scene localizer node: /scene_camera/image_raw + camera_info -> spray_interfaces/CropArray on
/perception/crops (frame base_link, stamp of the image) and geometry_msgs/TwistWithCovarianceStamped on
/perception/platform_velocity (frame base_link, the platform's velocity over the ground). The logic is in
crop_localization.py. Image transports, encodings and lens rectification: node_common.CameraIntake, as the
moment extractor's.

The camera's extrinsics (base_link -> scene_camera_optical) come from the robot's geometry file
(`spray_core/robot.yaml`, section scene_camera; the parameter `robot_geometry` names another), the one place the
simulator and the planner read the robot's mounting from too.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import TwistWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo

from spray_core.config import to_values
from spray_core.ros import qos, topics
from spray_core.ros.conversions import RawImage, stamp_to_sec
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import Crop, CropArray

from .config import SceneLocalizerConfig
from .node_common import CameraIntake, DiagnosticsReporter

NODE_NAME = "scene_localizer"
UNOBSERVED_VARIANCE = 1e6  # covariance of the twist components the scene camera does not observe


class SceneLocalizerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, SceneLocalizerConfig)
        self.p = p = Params(to_values(self.config))  # the same values by parameter name
        self.intake = CameraIntake(
            self, "scene camera", topics.SCENE_IMAGE, topics.SCENE_INFO, transport=self.config.image_transport
        )
        self.diag = DiagnosticsReporter(self, "localization", publisher=self.intake.publisher)
        check_unknown_parameters(self, p.names(), diagnostics=self.diag)
        # The camera's mounting comes from the robot's one geometry file, shared with the simulator and planner.
        self.base_from_camera = self.config.base_from_camera()
        self.localizer = None  # made with the first camera_info
        self.pub_crops = self.create_publisher(CropArray, topics.CROPS, qos.COMMAND_QOS)
        self.pub_vel = self.create_publisher(TwistWithCovarianceStamped, topics.PLATFORM_VELOCITY, qos.COMMAND_QOS)
        self.create_subscription(CameraInfo, topics.SCENE_INFO, self.intake.on_info, qos.SENSOR_QOS)
        self.intake.subscribe_images(self.on_image, qos.SENSOR_QOS)
        self.frames = 0
        self.get_logger().info(
            f"scene localizer: {self.intake.image_topic} -> {topics.CROPS}, {topics.PLATFORM_VELOCITY}"
        )

    def on_image(self, msg: RawImage) -> None:
        t0 = time.perf_counter()
        image = self.intake.read_image(msg)
        if image is None:
            return
        cam = self.intake.camera
        if cam is None:
            self.intake.diag_info.error(
                f"no camera_info received yet on {topics.SCENE_INFO}: cannot back-project, frame skipped"
            )
            return
        if not self.intake.check_size(image):
            return
        if self.localizer is None:
            self.localizer = self.config.localizer(cam)
        elif self.localizer.camera != cam:
            self.localizer.set_camera(cam)
        stamp = stamp_to_sec(msg.header.stamp)
        try:
            result = self.localizer.process(image, stamp)
        except ValueError as exc:
            self.diag.error(f"localization failed: {exc}")
            return
        crops = CropArray()
        crops.header.stamp = msg.header.stamp
        crops.header.frame_id = topics.BASE_LINK
        for tr in result.crops:
            c = Crop()
            c.id = int(tr.track_id)
            c.position.x, c.position.y, c.position.z = (float(v) for v in tr.position)
            c.diameter = float(tr.diameter)
            c.position_stddev = float(tr.position_stddev)
            c.observations = int(tr.observations)
            sec = int(np.floor(tr.last_seen))
            c.last_seen.sec = sec
            c.last_seen.nanosec = min(int(round((tr.last_seen - sec) * 1e9)), 999_999_999)
            crops.crops.append(c)
        self.pub_crops.publish(crops)
        v = result.velocity
        tw = TwistWithCovarianceStamped()
        tw.header.stamp = msg.header.stamp
        tw.header.frame_id = topics.BASE_LINK
        tw.twist.twist.linear.x = float(v.velocity[0])
        tw.twist.twist.linear.y = float(v.velocity[1])
        cov = np.diag([0.0, 0.0, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE, UNOBSERVED_VARIANCE])
        cov[:2, :2] = v.covariance
        tw.twist.covariance = [float(x) for x in cov.reshape(-1)]
        self.pub_vel.publish(tw)
        self.frames += 1
        dt = time.perf_counter() - t0
        level = self.diag.ok if v.valid else self.diag.warn
        level(
            "running" if v.valid else "running, platform velocity not observable (no crop tracks)",
            frames=self.frames,
            crops=len(result.crops),
            detections=len(result.detections),
            blobs=result.n_blobs,
            vx=float(v.velocity[0]),
            vy=float(v.velocity[1]),
            processing_ms=dt * 1e3,
        )


def main(args=None) -> int:
    return spin_node(SceneLocalizerNode, args, config=SceneLocalizerConfig)


if __name__ == "__main__":
    sys.exit(main())
