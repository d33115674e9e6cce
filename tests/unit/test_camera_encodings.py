"""image_to_array on what real cameras publish: yuv422 (UYVY), yuv422_yuy2 (YUYV) and the four Bayer mosaics, each
built here from a known RGB image by its definition (not through OpenCV), then read back to RGB; and such an image
through the compressed transport.

Run: scripts/run.sh python -m pytest tests/unit/test_camera_encodings.py -q
"""

import array

import numpy as np
import pytest
from sensor_msgs.msg import Image

from spray_core.ros.compressed_image import compress_image, decompress_image
from spray_core.ros.conversions import ImageFormatError, array_to_image, image_to_array

RNG = np.random.default_rng(7)


def message(encoding, width, height, rows: np.ndarray, pad: int = 0) -> Image:
    """An Image of `rows` (H, bytes per row) with `pad` junk bytes after each row."""
    rows = np.asarray(rows, np.uint8)
    if pad:
        rows = np.hstack([rows, np.full((rows.shape[0], pad), 0xAB, np.uint8)])
    msg = Image(encoding=encoding, width=width, height=height, step=rows.shape[1])
    msg.data = array.array("B", rows.tobytes())
    return msg


def rgb_to_yuv601(rgb: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 studio range (Y 16-235, U/V 16-240), what YUV 4:2:2 USB cameras send."""
    r, g, b = (rgb[..., i].astype(float) for i in range(3))
    y = 16 + 0.257 * r + 0.504 * g + 0.098 * b
    u = 128 - 0.148 * r - 0.291 * g + 0.439 * b
    v = 128 + 0.439 * r - 0.368 * g - 0.071 * b
    return np.stack([y, u, v], axis=-1)


def yuv601_to_rgb(y, u, v) -> np.ndarray:
    """The inverse of rgb_to_yuv601 (BT.601 studio range), clipped to 0..255."""
    c, d, e = 1.164 * (y - 16.0), u - 128.0, v - 128.0
    rgb = np.stack([c + 1.596 * e, c - 0.392 * d - 0.813 * e, c + 2.017 * d], axis=-1)
    return np.clip(rgb, 0, 255)


@pytest.mark.parametrize("encoding", ["yuv422", "yuv422_yuy2"])
@pytest.mark.parametrize("pad", [0, 6])
def test_yuv422_recovers_the_colours(encoding, pad):
    h, w = 6, 10
    # a luma per pixel, a chroma per horizontal pixel pair (4:2:2), inside the colours RGB can hold
    y = RNG.integers(60, 180, (h, w)).astype(float)
    u = RNG.integers(100, 156, (h, w // 2)).astype(float)
    v = RNG.integers(100, 156, (h, w // 2)).astype(float)
    expected = yuv601_to_rgb(y, np.repeat(u, 2, axis=1), np.repeat(v, 2, axis=1))
    macro = np.empty((h, w // 2, 4))
    if encoding == "yuv422":  # ROS's yuv422 is UYVY: U0 Y0 V0 Y1
        macro[..., 0], macro[..., 1], macro[..., 2], macro[..., 3] = u, y[:, 0::2], v, y[:, 1::2]
    else:  # YUYV: Y0 U0 Y1 V0
        macro[..., 0], macro[..., 1], macro[..., 2], macro[..., 3] = y[:, 0::2], u, y[:, 1::2], v
    rows = macro.astype(np.uint8).reshape(h, 2 * w)
    out = image_to_array(message(encoding, w, h, rows, pad))
    assert out.shape == (h, w, 3) and out.dtype == np.uint8
    err = np.abs(out.astype(float) - expected)
    assert err.max() <= 2.0, f"{encoding}: max colour error {err.max():.1f} (swapped bytes give tens of levels)"


def test_yuv422_grey_pairs_keep_each_pixels_level_and_u_v_are_not_swapped():
    # grey pixels of different levels in one pair: the luma order; pure red: U and V in their places
    w, h = 4, 2
    uyvy = np.array([[128, 60, 128, 200, 90, 82, 240, 82]] * h, np.uint8)  # grey 60|200 pair, then red-ish pair
    out = image_to_array(message("yuv422", w, h, uyvy)).astype(int)
    lvl = lambda y: 1.164 * (y - 16)  # noqa: E731
    np.testing.assert_allclose(out[0, 0], [lvl(60)] * 3, atol=2)
    np.testing.assert_allclose(out[0, 1], [lvl(200)] * 3, atol=2)
    r, g, b = out[0, 2]
    assert r > 200 and g < 40 and b < 40, f"V carries red: got {out[0, 2]}"


def mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """The Bayer mosaic named by ROS: `pattern` is the top-left 2x2 cell read row by row (e.g. 'rggb')."""
    ch = {"r": 0, "g": 1, "b": 2}
    out = np.empty(rgb.shape[:2], np.uint8)
    for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        out[dy::2, dx::2] = rgb[dy::2, dx::2, ch[pattern[k]]]
    return out


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_recovers_the_colours(pattern):
    h, w = 12, 16
    # a smooth image (demosaicing interpolates): a constant colour plus gentle ramps, all channels different
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.stack([190 + 2 * xx, 110 + yy, 40 + xx + yy], axis=-1).astype(np.uint8)
    msg = message(f"bayer_{pattern}8", w, h, mosaic(rgb, pattern), pad=4)
    out = image_to_array(msg).astype(int)
    inner = (slice(2, -2), slice(2, -2))  # demosaicing guesses at the border
    err = np.abs(out[inner] - rgb[inner].astype(int))
    assert err.max() <= 2, f"bayer_{pattern}8: max error {err.max()} (a wrong pattern swaps channels: ~150)"


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_array_to_image_writes_the_bayer_mosaic(pattern):
    """What the simulator's hand camera sends with `hand_encoding: bayer_rggb8`: the mosaic of the definition
    above, a byte per pixel; odd sizes and grey input are refused."""
    rgb = RNG.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    msg = array_to_image(rgb, f"bayer_{pattern}8", stamp=5, frame_id="cam")
    assert (msg.encoding, msg.width, msg.height, msg.step, msg.header.frame_id) == (f"bayer_{pattern}8", 8, 6, 8, "cam")
    np.testing.assert_array_equal(np.frombuffer(msg.data, np.uint8).reshape(6, 8), mosaic(rgb, pattern))
    with pytest.raises(ImageFormatError, match="even"):
        array_to_image(rgb[:5], f"bayer_{pattern}8")
    with pytest.raises(ImageFormatError, match="RGB"):
        array_to_image(rgb[:, :, 0], f"bayer_{pattern}8")


@pytest.mark.parametrize("encoding", ["yuv422", "bayer_rggb8"])
def test_camera_encodings_through_the_compressed_transport(encoding):
    h, w = 8, 8
    rgb = np.full((h, w, 3), (180, 90, 40), np.uint8)
    if encoding == "yuv422":
        y, u, v = (int(round(c)) for c in rgb_to_yuv601(rgb[:1, :1])[0, 0])
        rows = np.tile(np.array([u, y, v, y], np.uint8), (h, w // 2))
    else:
        rows = mosaic(rgb, "rggb")
    msg = message(encoding, w, h, rows)
    packed = compress_image(msg, "png")
    assert packed.format == "rgb8; png compressed bgr8"  # stored as the RGB it converts to
    back = decompress_image(packed)
    assert back.encoding == "rgb8"
    np.testing.assert_array_equal(image_to_array(back), image_to_array(msg))
