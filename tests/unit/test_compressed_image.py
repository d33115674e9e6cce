"""spray_core.ros.compressed_image: Image <-> CompressedImage as image_transport's compressed plugin writes them.

Round trips against the original pixels: PNG exactly (every encoding, padded rows, from CDR bytes), JPEG within
a bound of the quality; the format strings and topic names of image_transport; a decoding checked against an
independent decoder path (cv2.imdecode of the bytes, by hand); every bad input a clear ImageFormatError.

Run: scripts/run.sh python -m pytest tests/unit/test_compressed_image.py -q
"""

import array

import cv2
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage, Image

from spray_core.errors import InvalidInputError
from spray_core.ros.compressed_image import (
    compress_image,
    compressed_topic,
    decompress_image,
    encode_params,
    format_string,
    parse_format,
    raw_topic,
)
from spray_core.ros.conversions import ImageFormatError, array_to_image, image_to_array, parse_image_cdr


def scene(h=48, w=64, seed=0) -> np.ndarray:
    """A leaf-like blob on soil with sensor noise (RGB): compresses like the simulator's frames."""
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (110, 80, 50)
    yy, xx = np.mgrid[0:h, 0:w]
    img[(yy - h / 2) ** 2 + (xx - w / 3) ** 2 < (h / 4) ** 2] = (40, 160, 40)
    noise = rng.integers(-6, 7, size=img.shape)
    return np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_png_round_trip_is_exact(encoding):
    rgb = scene()
    pixels = rgb if encoding != "mono8" else rgb[:, :, 1].copy()
    msg = array_to_image(pixels, encoding, stamp=1_234_567_890_123, frame_id="hand_camera_optical")
    packed = compress_image(msg, "png")
    assert packed.header.stamp == msg.header.stamp and packed.header.frame_id == "hand_camera_optical"
    back = decompress_image(packed)
    assert (back.encoding, back.width, back.height) == (encoding, 64, 48)
    assert back.header.stamp == msg.header.stamp and back.header.frame_id == "hand_camera_optical"
    np.testing.assert_array_equal(image_to_array(back), pixels)
    assert bytes(back.data) == bytes(msg.data)  # the very bytes, channel order included


def test_png_from_serialized_bytes_with_row_padding():
    """The recorder's path: a RawImage parsed from CDR (a view of the buffer), rows padded to a larger step."""
    rgb = scene(seed=3)
    h, w = rgb.shape[:2]
    padded = np.zeros((h, w * 3 + 8), np.uint8)
    padded[:, : w * 3] = rgb.reshape(h, -1)
    msg = Image(height=h, width=w, encoding="rgb8", step=w * 3 + 8)
    msg.data = array.array("B", padded.tobytes())
    raw = parse_image_cdr(serialize_message(msg))
    np.testing.assert_array_equal(image_to_array(decompress_image(compress_image(raw, "png"))), rgb)


# the frames' own noise (uniform +-6, mean |n| 3.2) dominates the error: JPEG smooths it away
@pytest.mark.parametrize("quality,bound", [(95, 4.0), (90, 4.5), (50, 6.0)])
def test_jpeg_round_trip_close_to_the_original(quality, bound):
    rgb = scene(h=96, w=128, seed=1)
    back = image_to_array(decompress_image(compress_image(array_to_image(rgb, "rgb8"), "jpeg", jpeg_quality=quality)))
    err = np.abs(back.astype(int) - rgb.astype(int))
    assert back.shape == rgb.shape
    assert err.mean() < bound, err.mean()
    assert not np.array_equal(back, rgb)  # lossy: the test would notice a silent PNG


def test_jpeg_quality_trades_size():
    msg = array_to_image(scene(h=96, w=128, seed=2), "rgb8")
    sizes = [len(compress_image(msg, "jpeg", jpeg_quality=q).data) for q in (30, 60, 90)]
    assert sizes[0] < sizes[1] < sizes[2]


def test_formats_are_image_transports():
    msg = array_to_image(scene(), "rgb8")
    assert compress_image(msg, "jpeg").format == "rgb8; jpeg compressed bgr8"
    assert compress_image(msg, "png").format == "rgb8; png compressed bgr8"
    assert compress_image(array_to_image(scene()[:, :, 0].copy(), "mono8"), "png").format == "mono8; png compressed "
    assert format_string("bgr8", "jpeg") == "bgr8; jpeg compressed bgr8"
    assert parse_format("rgb8; jpeg compressed bgr8") == ("rgb8", "jpeg")
    assert parse_format("mono8; png compressed ") == ("mono8", "png")
    assert parse_format("jpeg") == (None, "jpeg") and parse_format("png") == (None, "png")


def test_stored_bytes_are_bgr_as_image_transport_stores_them():
    """Independent of our decoder: cv2.imdecode of the data gives the BGR pixels of the RGB image."""
    rgb = scene(seed=4)
    packed = compress_image(array_to_image(rgb, "rgb8"), "png")
    decoded = cv2.imdecode(np.frombuffer(packed.data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(decoded, rgb[:, :, ::-1])


def test_bare_format_decodes_to_bgr8():
    """A publisher that wrote format 'png' only (older image_transport): OpenCV's bgr8, the pixels intact."""
    rgb = scene(seed=5)
    ok, buf = cv2.imencode(".png", rgb[:, :, ::-1].copy())
    assert ok
    msg = CompressedImage(format="png")
    msg.data = array.array("B", buf.tobytes())
    back = decompress_image(msg)
    assert back.encoding == "bgr8"
    np.testing.assert_array_equal(image_to_array(back), rgb)


def test_topic_names():
    assert compressed_topic("/hand_camera/image_raw") == "/hand_camera/image_raw/compressed"
    assert raw_topic("/hand_camera/image_raw/compressed") == "/hand_camera/image_raw"
    with pytest.raises(InvalidInputError, match="not an image_transport compressed topic"):
        raw_topic("/hand_camera/image_raw")


def test_bad_inputs_say_what_is_wrong():
    msg = array_to_image(scene(), "rgb8")
    with pytest.raises(InvalidInputError, match="unknown image codec 'webp'"):
        compress_image(msg, "webp")
    with pytest.raises(InvalidInputError, match="JPEG quality must be in 1..100"):
        encode_params("jpeg", jpeg_quality=0)
    with pytest.raises(InvalidInputError, match="PNG compression level must be in 0..9"):
        encode_params("png", png_level=10)
    depth = Image(height=2, width=2, encoding="16UC1", step=4)
    depth.data = array.array("B", bytes(8))
    with pytest.raises(ImageFormatError, match="unsupported image encoding '16UC1'"):
        compress_image(depth, "png")
    truncated = array_to_image(scene(), "rgb8")
    truncated.data = truncated.data[:-10]
    with pytest.raises(ImageFormatError, match="truncated"):
        compress_image(truncated, "jpeg")
    with pytest.raises(ImageFormatError, match="neither png nor jpeg"):
        decompress_image(CompressedImage(format="16UC1; compressedDepth png"))
    with pytest.raises(ImageFormatError, match="has no data"):
        decompress_image(CompressedImage(format="rgb8; png compressed bgr8"))
    garbage = CompressedImage(format="rgb8; png compressed bgr8")
    garbage.data = array.array("B", b"not a png at all")
    with pytest.raises(ImageFormatError, match="not a decodable png image"):
        decompress_image(garbage)
    mono_as_rgb = compress_image(array_to_image(scene()[:, :, 0].copy(), "mono8"), "png")
    mono_as_rgb.format = "rgb8; png compressed bgr8"
    with pytest.raises(ImageFormatError, match="decodes to 1 channel"):
        decompress_image(mono_as_rgb)
