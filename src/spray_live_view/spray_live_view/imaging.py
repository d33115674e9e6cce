"""Camera images for the link (no rclpy): a rate limit on the wall clock and JPEG compression.

The limit is taken before a frame is even parsed, so a frame that is not sent costs a clock read; in lockstep the
simulator runs several times faster than real time, which is why the rate is wall-clock time, what a link and a
viewer feel.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from spray_core.errors import InvalidInputError


class RateLimiter:
    """At most `rate` passes per second on average, none closer than half a period to the last one.

    Pass k is due at due_k; after it, due_{k+1} = max(due_k + period, t_k + period / 2): a source faster than
    the rate gets exactly the rate (a late pass is made up for by the next one coming sooner, down to half a
    period), a slower one passes every frame, and in any window of length T at most T * rate + 2 pass."""

    def __init__(self, rate_hz: float):
        rate_hz = float(rate_hz)
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate must be a positive number of Hz, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self._due: float | None = None
        self.passed = 0
        self.skipped = 0

    def ready(self, now_s: float) -> bool:
        """Whether a frame at steady time `now_s` (s) may go; a True counts as sent."""
        if self._due is not None and now_s < self._due:
            self.skipped += 1
            return False
        if self._due is None or now_s < self._due - 2.0 * self.period:  # first pass, or the clock went back
            self._due = now_s + self.period
        else:
            self._due = max(self._due + self.period, now_s + 0.5 * self.period)
        self.passed += 1
        return True


def encode_jpeg(pixels: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an (H, W, 3) RGB or (H, W) grey uint8 image (spray_core.ros.conversions.image_to_array's
    output) at `quality` (1..100). InvalidInputError for anything else."""
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 1 <= quality <= 100:
        raise InvalidInputError(f"JPEG quality must be an integer in 1..100, got {quality!r}")
    if not isinstance(pixels, np.ndarray) or pixels.dtype != np.uint8:
        raise InvalidInputError(f"JPEG input must be a uint8 array, got {getattr(pixels, 'dtype', type(pixels))}")
    if pixels.ndim not in (2, 3) or 0 in pixels.shape[:2]:
        raise InvalidInputError(f"JPEG input must be a non-empty (H, W, 3) or (H, W) image, got {pixels.shape}")
    if pixels.ndim == 3 and pixels.shape[2] == 3:
        bgr = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)  # OpenCV writes BGR
    elif pixels.ndim == 2 or (pixels.ndim == 3 and pixels.shape[2] == 1):
        bgr = np.ascontiguousarray(pixels)
    else:
        raise InvalidInputError(f"JPEG input must be (H, W, 3) RGB or (H, W) grey, got shape {pixels.shape}")
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV refuses only what is checked above
        raise InvalidInputError(f"OpenCV could not encode a {pixels.shape} image as JPEG")
    return buf.tobytes()
