"""sensor_msgs/Image <-> sensor_msgs/CompressedImage, as image_transport's `compressed` plugin writes them, so
Foxglove, rosbag2 and image_transport subscribers read our recordings (no rclpy here).

Conventions (compressed_image_transport's compressed_publisher.cpp / compressed_subscriber.cpp):
- the topic is `<image topic>/compressed` (`compressed_topic`, `raw_topic`);
- the header is the image's; `format` is "<image encoding>; <codec> compressed <stored encoding>": a colour
  image is stored as bgr8 (OpenCV's channel order), mono8 as itself with nothing after "compressed ", e.g.
  "rgb8; jpeg compressed bgr8", "rgb8; png compressed bgr8", "mono8; png compressed ";
- decoding restores the original encoding named before the ';' (a bare "jpeg" or "png", as older publishers
  wrote, decodes to bgr8 or mono8).

PNG is lossless (`decompress_image(compress_image(m, "png"))` has m's pixels); JPEG changes pixels (the quality,
1-100, trades size for error). Pixels go through conversions.image_to_array / array_to_image, so the encodings, the
row padding and the errors for a malformed image are theirs.
"""

from __future__ import annotations

import array

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from ..errors import InvalidInputError
from .conversions import CHANNELS, ImageFormatError, array_to_image, image_to_array

CODECS = ("png", "jpeg")
SUFFIX = "/compressed"
_EXTENSIONS = {"png": ".png", "jpeg": ".jpg"}


def compressed_topic(image_topic: str) -> str:
    """'/hand_camera/image_raw' -> '/hand_camera/image_raw/compressed' (image_transport's topic name)."""
    return image_topic.rstrip("/") + SUFFIX


def raw_topic(topic: str) -> str:
    """'/x/image_raw/compressed' -> '/x/image_raw'; InvalidInputError when the name has no /compressed suffix."""
    if not topic.endswith(SUFFIX) or len(topic) == len(SUFFIX):
        raise InvalidInputError(f"topic '{topic}' is not an image_transport compressed topic (<image>{SUFFIX})")
    return topic[: -len(SUFFIX)]


def format_string(encoding: str, codec: str) -> str:
    """The CompressedImage.format image_transport writes: 'rgb8; jpeg compressed bgr8', 'mono8; png compressed '."""
    _check_codec(codec)
    stored = "bgr8" if CHANNELS.get(encoding) == 3 else ""
    return f"{encoding}; {codec} compressed {stored}"


def parse_format(fmt: str) -> tuple[str | None, str]:
    """CompressedImage.format -> (original encoding or None for a bare codec name, codec). ImageFormatError for
    a format that names neither png nor jpeg (e.g. compressedDepth's, or theora)."""
    head, sep, tail = fmt.partition(";")
    if not sep:  # older publishers: the codec alone ("jpeg", "png")
        codec = head.strip().lower()
        encoding = None
    else:
        encoding = head.strip() or None
        words = tail.split()
        codec = words[0].lower() if len(words) >= 2 and words[1] == "compressed" else ""
    if codec == "jpg":
        codec = "jpeg"
    if codec not in CODECS:
        raise ImageFormatError(f"compressed image format {fmt!r} is neither png nor jpeg (image_transport compressed)")
    return encoding, codec


def _check_codec(codec: str) -> None:
    if codec not in CODECS:
        raise InvalidInputError(f"unknown image codec '{codec}' (choose from {', '.join(CODECS)})")


def encode_params(codec: str, jpeg_quality: int = 90, png_level: int = 3) -> list[int]:
    """cv2.imencode parameters; InvalidInputError for a quality outside 1-100 or a PNG level outside 0-9."""
    _check_codec(codec)
    if codec == "jpeg":
        if not 1 <= int(jpeg_quality) <= 100:
            raise InvalidInputError(f"JPEG quality must be in 1..100, got {jpeg_quality}")
        return [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    if not 0 <= int(png_level) <= 9:
        raise InvalidInputError(f"PNG compression level must be in 0..9, got {png_level}")
    return [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)]


def compress_image(msg, codec: str = "jpeg", jpeg_quality: int = 90, png_level: int = 3) -> CompressedImage:
    """sensor_msgs/Image (or a conversions.RawImage, read straight from CDR) -> sensor_msgs/CompressedImage with
    the same header. A camera encoding (yuv422, bayer_*8) is stored as the RGB image_to_array makes of it and
    named rgb8, so it decodes to that. ImageFormatError for a malformed image or an unsupported encoding."""
    params = encode_params(codec, jpeg_quality, png_level)
    pixels = image_to_array(msg)  # RGB or grey, whatever the message's encoding
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(_EXTENSIONS[codec], pixels, params)
    if not ok:
        raise ImageFormatError(f"{codec} encoding of a {msg.width}x{msg.height} {msg.encoding} image failed")
    out = CompressedImage()
    out.header = msg.header
    out.format = format_string(msg.encoding if msg.encoding in CHANNELS else "rgb8", codec)
    data = array.array("B")  # the field's native type: one memcpy (see conversions.array_to_image)
    data.frombytes(buf.tobytes())
    out.data = data
    return out


def decompress_image(msg: CompressedImage) -> Image:
    """sensor_msgs/CompressedImage (png or jpeg) -> sensor_msgs/Image in the original encoding, same header.
    ImageFormatError for an unknown format, undecodable data, or pixels that do not fit the named encoding."""
    encoding, codec = parse_format(msg.format)
    buf = np.frombuffer(msg.data, dtype=np.uint8) if len(msg.data) else np.zeros(0, np.uint8)
    if buf.size == 0:
        raise ImageFormatError(f"compressed image ({msg.format!r}) has no data")
    pixels = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise ImageFormatError(f"compressed image data ({buf.size} bytes) is not a decodable {codec} image")
    if pixels.dtype != np.uint8:
        raise ImageFormatError(f"compressed image decodes to {pixels.dtype} pixels; only 8-bit images are supported")
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR)
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    if encoding is None:
        encoding = "bgr8" if channels == 3 else "mono8"
    if encoding not in CHANNELS:
        raise ImageFormatError(f"compressed image names encoding {encoding!r}; supported: {', '.join(CHANNELS)}")
    if CHANNELS[encoding] != channels:
        raise ImageFormatError(f"compressed image decodes to {channels} channel(s), its format says {encoding}")
    rgb = cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB) if channels == 3 else pixels
    return array_to_image(rgb, encoding, stamp=msg.header.stamp, frame_id=msg.header.frame_id)
