"""Conversions between ROS messages and the numpy / spray_core types the algorithm core works with.

Images: `image_to_array` returns RGB (rgb8, bgr8, and what USB and machine-vision cameras publish: yuv422 = UYVY,
yuv422_yuy2 = YUYV, the four bayer_*8 mosaics, demosaiced by OpenCV) or grey (mono8) uint8 arrays and raises
`ImageFormatError` with a message that says what is wrong with a malformed image; `array_to_image` fills
`sensor_msgs/Image` without a per-element Python loop (about 0.3-0.6 ms for a 1296x966 rgb8 frame; see
scripts/bench_image_transport.py).
"""

from __future__ import annotations

import array
import math
import struct
from dataclasses import dataclass

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped, TwistStamped
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from ..camera import PinholeCamera
from ..errors import InvalidInputError
from ..lens import LensModel
from ..transforms import quaternion_of

# encoding -> channels of the encodings array_to_image writes (and image_to_array reads); 8-bit channels.
CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1}
# Camera encodings image_to_array reads and converts to RGB: encoding -> (bytes per pixel, cv2 conversion code).
# ROS names a Bayer mosaic by its top-left 2x2 cell, OpenCV by the second row's middle pair: ROS's bayer_rggb8
# is OpenCV's BayerBG (cv_bridge's table; tests/unit/test_ros_conversions.py builds each mosaic from RGB).
CAMERA_ENCODINGS = {
    "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY),  # ROS's yuv422 is U Y0 V Y1 (UYVY)
    "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUY2),  # Y0 U Y1 V (YUYV)
    "bayer_rggb8": (1, cv2.COLOR_BayerBG2RGB),
    "bayer_bggr8": (1, cv2.COLOR_BayerRG2RGB),
    "bayer_gbrg8": (1, cv2.COLOR_BayerGR2RGB),
    "bayer_grbg8": (1, cv2.COLOR_BayerGB2RGB),
}
SUPPORTED_ENCODINGS = (*CHANNELS, *CAMERA_ENCODINGS)
BAYER_WRITTEN = tuple(e for e in CAMERA_ENCODINGS if e.startswith("bayer_"))  # array_to_image writes them too


class ImageFormatError(ValueError):
    """A sensor_msgs/Image that cannot be read as the image it claims to be."""


# Time ----------------------------------------------------------------------------------------------


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time."""
    ns = int(ns)
    if ns < 0:
        raise InvalidInputError(f"a stamp cannot be negative, got {ns} ns")
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def _as_stamp(stamp) -> Time:
    """Accept a builtin_interfaces/Time, an rclpy Time (has .to_msg()), integer nanoseconds or None (zero)."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    if hasattr(stamp, "to_msg"):
        return stamp.to_msg()
    if isinstance(stamp, (int, np.integer)):
        return ns_to_stamp(int(stamp))
    raise InvalidInputError(f"stamp must be builtin_interfaces/Time, rclpy Time or int ns, got {type(stamp).__name__}")


# Images --------------------------------------------------------------------------------------------


def image_to_array(msg: Image, copy: bool = False) -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) RGB uint8 (rgb8, bgr8, yuv422, yuv422_yuy2, bayer_*8) or (H, W) uint8
    (mono8).

    rgb8 and mono8 give a view of the message's buffer (no copy) unless `copy`; a `step` with row padding
    is honoured (the padding is skipped, the view is then not C-contiguous). The other encodings are always
    converted into a contiguous RGB copy. Raises ImageFormatError for an unsupported encoding, zero size, an odd
    width (yuv422: two pixels share their chroma) or an odd width/height (Bayer: 2x2 cells), empty or truncated
    data, a step smaller than width * bytes per pixel, or a data length that disagrees with step * height.
    """
    encoding = msg.encoding
    if encoding in CHANNELS:
        channels, conversion = CHANNELS[encoding], None
    elif encoding in CAMERA_ENCODINGS:
        channels, conversion = CAMERA_ENCODINGS[encoding]
    else:
        raise ImageFormatError(f"unsupported image encoding {encoding!r} (supported: {', '.join(SUPPORTED_ENCODINGS)})")
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    if width <= 0 or height <= 0:
        raise ImageFormatError(f"image has zero size: {width}x{height} ({encoding})")
    if encoding.startswith("yuv422") and width % 2:
        raise ImageFormatError(f"{encoding} image width {width} is odd: pixel pairs share U and V")
    if encoding.startswith("bayer") and (width % 2 or height % 2):
        raise ImageFormatError(f"{encoding} image {width}x{height} has an odd side: the mosaic has 2x2 cells")
    row_bytes = width * channels
    if step < row_bytes:
        raise ImageFormatError(
            f"image step {step} is smaller than width*bytes per pixel = {width}*{channels} = {row_bytes} ({encoding})"
        )
    data = msg.data
    try:
        buf = np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError):  # a plain list of ints (only possible when field checks are bypassed)
        buf = np.asarray(data, dtype=np.uint8).reshape(-1)
    expected = step * height
    if buf.size == 0:
        raise ImageFormatError(f"image data is empty, expected {expected} bytes for {width}x{height} {encoding}")
    if buf.size < expected:
        raise ImageFormatError(
            f"image data is truncated: {buf.size} bytes, expected step*height = {step}*{height} = {expected}"
        )
    if buf.size != expected:
        raise ImageFormatError(
            f"image data length {buf.size} disagrees with step*height = {step}*{height} = {expected}"
        )
    rows = buf.reshape(height, step)
    pixels = rows[:, :row_bytes]
    if conversion is not None:
        shape = (height, width, 2) if channels == 2 else (height, width)
        return cv2.cvtColor(np.ascontiguousarray(pixels).reshape(shape), conversion)
    if channels == 3:
        out = pixels.reshape(height, width, 3)
        if encoding == "bgr8":  # OpenCV's SIMD swap: 0.15 ms for 1296x966, numpy's [..., ::-1] copy 4 ms
            return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)
    else:
        out = pixels
    return out.copy() if copy else out


@dataclass
class RawImage:
    """A sensor_msgs/Image read straight from its serialized CDR bytes (`parse_image_cdr`): the same fields, the
    pixels a view of the received buffer. Deserializing a 640x480 rgb8 image into a Python message costs 0.8 ms
    (3.4 ms for the scene camera's 1296x966) of the 33 ms a frame has; this costs microseconds."""

    header: Header
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview


def parse_image_cdr(data) -> RawImage:
    """Parse a serialized sensor_msgs/Image (CDR, either byte order). ImageFormatError for truncated or corrupt
    bytes; the fields' own checks are image_to_array's."""
    buf = memoryview(data).cast("B")
    if len(buf) < 4:
        raise ImageFormatError(f"serialized image too short: {len(buf)} bytes")
    order = "<" if buf[1] & 0x01 else ">"
    base, pos = 4, 4

    def take(fmt: str, size: int):
        nonlocal pos
        pos = base + ((pos - base + size - 1) // size) * size  # CDR alignment, relative to the payload start
        if pos + size > len(buf):
            raise ImageFormatError(f"serialized image truncated at byte {pos} of {len(buf)}")
        value = struct.unpack_from(order + fmt, buf, pos)[0]
        pos += size
        return value

    def string() -> str:
        nonlocal pos
        n = take("I", 4)
        if n < 1 or pos + n > len(buf):
            raise ImageFormatError(f"serialized image: a string of {n} bytes does not fit ({len(buf)} bytes)")
        text = bytes(buf[pos : pos + n - 1]).decode("utf-8", "replace")
        pos += n
        return text

    sec, nsec = take("i", 4), take("I", 4)
    frame_id = string()
    height, width = take("I", 4), take("I", 4)
    encoding = string()
    if pos + 1 > len(buf):
        raise ImageFormatError("serialized image truncated before is_bigendian")
    is_bigendian = buf[pos]
    pos += 1
    step = take("I", 4)
    n = take("I", 4)
    if pos + n > len(buf):
        raise ImageFormatError(f"serialized image data truncated: {len(buf) - pos} of {n} bytes")
    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = sec, nsec
    return RawImage(header, height, width, encoding, is_bigendian, step, buf[pos : pos + n])


def array_to_image(array_, encoding: str = "rgb8", stamp=None, frame_id: str = "") -> Image:
    """(H, W, 3) RGB uint8 (rgb8, bgr8, bayer_*8) or (H, W) / (H, W, 1) uint8 (mono8) -> sensor_msgs/Image.

    The message has no row padding. The array is always RGB for the colour encodings: with "bgr8" the
    channels are swapped into the message, so `image_to_array(array_to_image(a, e))` equals `a` for rgb8, bgr8
    and mono8 (a Bayer mosaic keeps one channel per pixel: reading it back demosaics). `stamp`:
    builtin_interfaces/Time, rclpy Time or int nanoseconds.
    """
    if encoding in BAYER_WRITTEN:
        return _bayer_image(np.asarray(array_), encoding, stamp, frame_id)
    if encoding not in CHANNELS:
        raise ImageFormatError(
            f"unsupported encoding {encoding!r} for array_to_image (it writes {', '.join((*CHANNELS, *BAYER_WRITTEN))})"
        )
    a = np.asarray(array_)
    if a.dtype != np.uint8:
        raise ImageFormatError(f"image array must be uint8, got {a.dtype}")
    channels = CHANNELS[encoding]
    if channels == 1 and a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    expected_ndim = 3 if channels == 3 else 2
    if a.ndim != expected_ndim or (channels == 3 and a.shape[2] != 3):
        want = "(H, W, 3)" if channels == 3 else "(H, W)"
        raise ImageFormatError(f"{encoding} needs a {want} array, got shape {a.shape}")
    height, width = a.shape[:2]
    if width == 0 or height == 0:
        raise ImageFormatError(f"image has zero size: {width}x{height}")
    a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR) if encoding == "bgr8" else np.ascontiguousarray(a)
    msg = Image()
    msg.header.stamp = _as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height = height
    msg.width = width
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = width * channels
    # array.array('B') is the field's native type: the setter stores it as is when ROS_PYTHON_CHECK_FIELDS=1
    # and copies it with one memcpy otherwise; bytes would be scanned element by element when fields are
    # checked (~380 ms for a 1296x966 rgb8 frame against 0.3 ms).
    data = array.array("B")
    data.frombytes(memoryview(a).cast("B"))
    msg.data = data
    return msg


def _bayer_image(rgb: np.ndarray, encoding: str, stamp, frame_id: str) -> Image:
    """(H, W, 3) RGB uint8 with even H and W -> the Bayer mosaic `encoding` (what a colour machine-vision camera
    sends: one byte per pixel, a third of rgb8's), each pixel keeping the one channel of its filter."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageFormatError(f"{encoding} is written from an (H, W, 3) uint8 RGB array, got {rgb.dtype} {rgb.shape}")
    height, width = rgb.shape[:2]
    if height == 0 or width == 0 or height % 2 or width % 2:
        raise ImageFormatError(f"{encoding} needs an even, non-zero width and height, got {width}x{height}")
    pattern = encoding[len("bayer_") : len("bayer_") + 4]  # the top-left 2x2 cell, row by row
    mosaic = np.empty((height, width), np.uint8)
    for k, colour in enumerate(pattern):
        dy, dx = divmod(k, 2)
        mosaic[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(colour)]
    msg = array_to_image(mosaic, "mono8", stamp=stamp, frame_id=frame_id)
    msg.encoding = encoding
    return msg


# Cameras -------------------------------------------------------------------------------------------


def camera_info_to_lens(msg: CameraInfo) -> LensModel:
    """sensor_msgs/CameraInfo -> LensModel (spray_core.lens): K, the distortion (plumb_bob with 5 coefficients,
    rational_polynomial with 8; zero or empty D is no distortion, whatever the model), R and P's 3x3 (the ideal
    camera a rectified image belongs to; K when P is all zero).

    Raises InvalidInputError for a non-positive size, a zero (uncalibrated) or non-finite K, a K or P with skew,
    non-finite D, a model other than those two with non-zero D, a D of the wrong length, or an R that is no
    rotation.
    """
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise InvalidInputError(f"camera_info has a non-positive size {width}x{height}")
    k = np.asarray(msg.k, dtype=float).reshape(-1)
    if k.size != 9:
        raise InvalidInputError(f"camera_info K must have 9 elements, got {k.size}")
    if not np.all(np.isfinite(k)):
        raise InvalidInputError(f"camera_info K has non-finite values: {k.tolist()}")
    if not np.any(k):
        raise InvalidInputError("camera_info K is all zeros (uncalibrated camera)")
    d = np.asarray(msg.d, dtype=float).reshape(-1)
    if not np.all(np.isfinite(d)):
        raise InvalidInputError(f"camera_info D has non-finite values: {d.tolist()}")
    camera = PinholeCamera.from_k(width, height, k)
    if not np.any(d):
        return LensModel(camera)  # no distortion: the image is used as it is, with K (R and P as published)
    p = np.asarray(msg.p, dtype=float).reshape(-1)
    rectified = None
    if p.size == 12 and np.all(np.isfinite(p)) and np.any(p):
        rectified = PinholeCamera.from_k(width, height, p.reshape(3, 4)[:, :3].reshape(-1))
    try:
        return LensModel(camera, msg.distortion_model, tuple(d.tolist()), tuple(msg.r), rectified)
    except InvalidInputError as exc:
        raise InvalidInputError(f"camera_info: {exc}") from exc


def camera_info_to_camera(msg: CameraInfo) -> PinholeCamera:
    """sensor_msgs/CameraInfo -> the PinholeCamera (spray_core.camera) the stack's features are in: K for a
    camera without distortion, the rectified camera (P) for a distorted one, whose images the perception nodes
    rectify (spray_core.lens.Rectifier) before they measure anything. Errors: `camera_info_to_lens`."""
    return camera_info_to_lens(msg).rectified


def camera_to_camera_info(camera: PinholeCamera, stamp=None, frame_id: str = "", lens: LensModel | None = None):
    """PinholeCamera -> sensor_msgs/CameraInfo: plumb_bob with zero D, R = identity, P = [K | 0]; with `lens`
    (whose camera is `camera`) its model, D, R and P = [rectified K | 0]."""
    msg = CameraInfo()
    msg.header.stamp = _as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.width = int(camera.width)
    msg.height = int(camera.height)
    if lens is None:
        lens = LensModel(camera)
    elif lens.camera != camera:
        raise InvalidInputError("camera_to_camera_info: the lens belongs to another camera")
    msg.distortion_model = lens.model
    msg.d = [float(v) for v in lens.coefficients]
    msg.k = [float(v) for v in camera.K.reshape(-1)]
    msg.r = [float(v) for v in lens.rotation]
    msg.p = [float(v) for v in lens.rectified.P.reshape(-1)]
    return msg


# Twists --------------------------------------------------------------------------------------------


def twist_stamped_to_array(msg: TwistStamped) -> np.ndarray:
    """geometry_msgs/TwistStamped -> [vx, vy, vz, wx, wy, wz] (m/s, rad/s). Raises on non-finite values."""
    t = msg.twist
    v = np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z], dtype=float)
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"twist has non-finite values: {v.tolist()}")
    return v


def array_to_twist_stamped(velocity, stamp=None, frame_id: str = "") -> TwistStamped:
    """[vx, vy, vz, wx, wy, wz] (m/s, rad/s) -> geometry_msgs/TwistStamped.

    Raises InvalidInputError on a wrong size or non-finite values."""
    v = np.asarray(velocity, dtype=float).reshape(-1)
    if v.size != 6:
        raise InvalidInputError(f"a twist needs 6 values (vx, vy, vz, wx, wy, wz), got {v.size}")
    if not all(math.isfinite(x) for x in v):
        raise InvalidInputError(f"twist has non-finite values: {v.tolist()}")
    msg = TwistStamped()
    msg.header.stamp = _as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(x) for x in v[:3])
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (float(x) for x in v[3:])
    return msg


# Transforms ----------------------------------------------------------------------------------------


def transform_stamped(T: np.ndarray, parent: str, child: str, stamp=None) -> TransformStamped:
    """A 4x4 transform parent <- child (the child's pose in the parent) -> geometry_msgs/TransformStamped."""
    msg = TransformStamped()
    msg.header.stamp = _as_stamp(stamp)
    msg.header.frame_id = parent
    msg.child_frame_id = child
    t = msg.transform.translation
    t.x, t.y, t.z = T[:3, 3].tolist()
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = quaternion_of(T[:3, :3])
    return msg


class JointStateReader:
    """The positions and velocities of `joints` (in that order) out of a sensor_msgs/JointState that may name them
    in any order among others (extra joints ignored). The index of the last list of names seen is kept: at
    125 Hz the usual message costs no search.

        reader = JointStateReader(ACTIVE_JOINTS)
        q, qd = reader.read(msg)   # qd None when the message has no velocities (or NaN ones, as
                                   # joint_state_broadcaster sends for a joint without a velocity interface);
                                   # InvalidInputError when a joint is missing, the lengths disagree or a
                                   # position (or a velocity) is not finite
    """

    def __init__(self, joints):
        self.joints = tuple(joints)
        self._names: tuple | None = None
        self._index: list[int] = []

    def read(self, msg) -> tuple[np.ndarray, np.ndarray | None]:
        names = tuple(msg.name)
        if names != self._names:
            missing = [j for j in self.joints if j not in names]
            if missing:
                raise InvalidInputError(f"joint state lacks {missing} (names {list(names)})")
            self._names, self._index = names, [names.index(j) for j in self.joints]
        if len(msg.position) != len(names):
            raise InvalidInputError(f"joint state has {len(names)} names but {len(msg.position)} positions")
        position = np.asarray(msg.position, dtype=float)[self._index]
        velocity = np.asarray(msg.velocity, dtype=float)[self._index] if len(msg.velocity) == len(names) else None
        if velocity is not None and np.any(np.isnan(velocity)):
            velocity = None  # joint_state_broadcaster's NaN: the joint has no velocity state interface
        if not np.all(np.isfinite(position)) or (velocity is not None and not np.all(np.isfinite(velocity))):
            raise InvalidInputError(
                f"joint state has non-finite values: positions {position.tolist()}, "
                f"velocities {None if velocity is None else velocity.tolist()}"
            )
        return position, velocity
