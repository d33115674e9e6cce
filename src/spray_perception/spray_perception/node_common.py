"""What both perception nodes share: the image / camera_info intake with its diagnostics. Imports rclpy (nodes
only); their parameters are declared from `config.py`."""

from __future__ import annotations

from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.lens import Rectifier
from spray_core.ros.compressed_image import compressed_topic, decompress_image
from spray_core.ros.conversions import ImageFormatError, camera_info_to_lens, image_to_array, parse_image_cdr
from spray_core.ros.diagnostics import DiagnosticsReporter


class CameraIntake:
    """Validates images and camera_infos of one camera; reports every rejection on /diagnostics (and the
    log). Images come raw or compressed (`transport`, image_transport's names); a calibrated camera_info with
    distortion makes `read_image` rectify each image (spray_core.lens.Rectifier, maps made once per camera_info)
    and `camera` the ideal camera of the rectified images."""

    def __init__(self, node, camera_name: str, image_topic: str, info_topic: str, transport: str = "raw"):
        if transport not in ("raw", "compressed"):
            raise InvalidInputError(f"image transport must be raw or compressed, got {transport!r}")
        self.node = node
        self.transport = transport
        self.image_topic = compressed_topic(image_topic) if transport == "compressed" else image_topic
        self.info_topic = info_topic
        self.diag_image = DiagnosticsReporter(node, f"{camera_name} image")
        self.diag_info = DiagnosticsReporter(node, f"{camera_name} camera_info", publisher=self.diag_image.publisher)
        self.camera: PinholeCamera | None = None
        self.rectifier: Rectifier | None = None  # None: the images are used as they come (no distortion)
        self._last_info_key = None
        self.rejected_images = 0
        self.rejected_infos = 0

    @property
    def publisher(self):
        return self.diag_image.publisher

    def subscribe_images(self, callback, profile) -> None:
        """Raw transport: subscribe to the image topic raw (the CDR bytes) and hand `callback` a RawImage read
        from them, with no Python message in between (0.8 ms a hand frame, 3.4 ms a scene frame saved).
        Compressed: subscribe to `<image>/compressed` and hand `callback` the decoded sensor_msgs/Image. Bytes
        that are no image, or a compressed image that does not decode, are reported and answered by nothing."""
        if self.transport == "compressed":
            self.node.create_subscription(CompressedImage, self.image_topic, self._on_compressed(callback), profile)
            return

        def on_raw(data) -> None:
            try:
                image = parse_image_cdr(data)
            except ImageFormatError as exc:
                self.rejected_images += 1
                self.diag_image.error(
                    f"image rejected: {exc}",
                    topic=self.image_topic,
                    rejected=self.rejected_images,
                    data_bytes=len(data),
                )
                return
            callback(image)

        self.node.create_subscription(Image, self.image_topic, on_raw, profile, raw=True)

    def _on_compressed(self, callback):
        def on_compressed(msg: CompressedImage) -> None:
            try:
                image = decompress_image(msg)
            except (ImageFormatError, ValueError) as exc:
                self.rejected_images += 1
                self.diag_image.error(
                    f"compressed image rejected: {exc}",
                    topic=self.image_topic,
                    rejected=self.rejected_images,
                    format=msg.format,
                    data_bytes=len(msg.data),
                )
                return
            callback(image)

        return on_compressed

    def on_info(self, msg: CameraInfo) -> None:
        key = (msg.width, msg.height, tuple(msg.k), msg.distortion_model, tuple(msg.d), tuple(msg.r), tuple(msg.p))
        if key == self._last_info_key and self.camera is not None:
            return
        try:
            lens = camera_info_to_lens(msg)
        except (InvalidInputError, ValueError) as exc:
            self.rejected_infos += 1
            self.diag_info.error(f"camera_info rejected: {exc}", topic=self.info_topic, rejected=self.rejected_infos)
            return
        was_rectifying = self.rectifier is not None
        self.rectifier = None if lens.is_ideal else Rectifier(lens)
        self.camera = camera = lens.rectified
        if self.rectifier is not None or was_rectifying:  # say once per lens what the images go through
            self.node.get_logger().info(
                f"{self.info_topic}: {lens.model} D={list(lens.coefficients)}: images rectified to fx={camera.fx:g} "
                f"fy={camera.fy:g} cx={camera.cx:g} cy={camera.cy:g}"
                if self.rectifier is not None
                else f"{self.info_topic}: no distortion any more, images used as they come"
            )
        self._last_info_key = key
        self.diag_info.ok(
            "camera_info accepted" + ("" if lens.is_ideal else f", images rectified ({lens.model})"),
            distortion=list(lens.coefficients),
            width=camera.width,
            height=camera.height,
            fx=camera.fx,
            fy=camera.fy,
            cx=camera.cx,
            cy=camera.cy,
        )

    def read_image(self, msg: Image):
        """RGB array of the message, or None after reporting why it was rejected."""
        try:
            if msg.encoding == "mono8":
                raise ImageFormatError("mono8 image: leaf segmentation needs colour (rgb8, bgr8, yuv422, bayer)")
            image = image_to_array(msg)
            rect = self.rectifier
            if rect is not None and image.shape[:2] == (rect.lens.camera.height, rect.lens.camera.width):
                image = rect.rectify(image)  # else check_size reports the mismatch
            return image
        except (ImageFormatError, ValueError) as exc:
            self.rejected_images += 1
            self.diag_image.error(
                f"image rejected: {exc}",
                topic=self.image_topic,
                rejected=self.rejected_images,
                encoding=msg.encoding,
                width=msg.width,
                height=msg.height,
                step=msg.step,
                data_bytes=len(msg.data),
            )
            return None

    def check_size(self, image) -> bool:
        """False (with a diagnostics error) when the image disagrees with the camera_info's size."""
        cam = self.camera
        if cam is None:
            return True
        h, w = image.shape[:2]
        if (w, h) != (cam.width, cam.height):
            self.diag_image.error(
                f"image is {w}x{h} but camera_info says {cam.width}x{cam.height}", topic=self.image_topic
            )
            return False
        return True
