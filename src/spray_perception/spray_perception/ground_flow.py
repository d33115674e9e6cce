"""Platform odometry from the soil seen by the scene camera: metric ground motion between frames. No rclpy.

The ground (base_link z = 0, the camera's height above it known from the mount) is the one surface whose height is
known, so its image motion gives the platform's travel in metres. Each frame, a strip of ground in front of the
robot is resampled into a bird's-eye view (a homography of the plane z = 0: `ground_to_image`), and the shift
between consecutive views is measured by phase correlation (sub-pixel; the few leaves in the strip move
differently and make a minor second peak). The shift is the ground's displacement in base_link; the platform moved
by its opposite. Summed, the displacements are the platform's travel since the start (`GroundOdometry.travel`),
which the crop localizer regresses each crop track against to find the crop's height from motion parallax.

A jolt (pitch, roll, heave of the platform) changes the camera's view of the plane for a frame or two: those
displacements are off by up to a few millimetres; the velocity is a median over a window, the travel a sum (their
errors average out over the ~0.1-0.3 m of travel a height fit uses).
"""

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError


@dataclass(frozen=True)
class GroundFlowConfig:
    x_range: tuple = (0.38, 0.78)  # m, base_link x of the ground strip (the image's lower part)
    y_range: tuple = (-0.56, -0.04)  # m, its y range (across the row)
    resolution: float = 0.002  # m per bird's-eye pixel
    min_response: float = 0.2  # phase-correlation peak below this: no measurement (untextured, blurred; the
    # simulator's soil gives 0.6-0.97)
    max_speed: float = 2.0  # m/s: a larger shift is a mismatch
    velocity_window: int = 5  # frames in the median velocity


def ground_to_image(camera: PinholeCamera, base_from_camera: np.ndarray) -> np.ndarray:
    """3x3 homography: (x, y, 1) of a point of the ground z = 0 in base_link -> homogeneous pixel."""
    T = np.linalg.inv(np.asarray(base_from_camera, dtype=float))  # camera_from_base
    K = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
    return K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])


class GroundOdometry:
    """Call `process(image, stamp)` per scene frame; `travel` and `velocity` are then up to date."""

    def __init__(self, camera: PinholeCamera, base_from_camera: np.ndarray, config: GroundFlowConfig | None = None):
        self.config = config or GroundFlowConfig()
        c = self.config
        if not (c.resolution > 0 and c.x_range[1] > c.x_range[0] and c.y_range[1] > c.y_range[0]):
            raise InvalidInputError(f"bad ground strip {c.x_range} x {c.y_range} at {c.resolution} m/px")
        self.size = (
            int(round((c.y_range[1] - c.y_range[0]) / c.resolution)),
            int(round((c.x_range[1] - c.x_range[0]) / c.resolution)),
        )  # (width, height) of the view
        # Bird's-eye pixel (i right = base -y, j down = base -x) -> ground point (x, y, 1).
        self._ground_from_view = np.array(
            [[0.0, -c.resolution, c.x_range[1]], [-c.resolution, 0.0, c.y_range[1]], [0.0, 0.0, 1.0]]
        )
        self.set_camera(camera, base_from_camera)
        self._window = cv2.createHanningWindow(self.size, cv2.CV_64F)
        self.reset()

    def set_camera(self, camera: PinholeCamera, base_from_camera: np.ndarray) -> None:
        self.camera = camera
        self._image_from_view = ground_to_image(camera, base_from_camera) @ self._ground_from_view

    def reset(self) -> None:
        self._prev: tuple[float, np.ndarray] | None = None
        self.travel = np.zeros(2)  # m, platform travel (x, y) in base_link since the start (or the last reset)
        self.velocities: deque = deque(maxlen=self.config.velocity_window)
        self.last_response = 0.0

    @property
    def velocity(self) -> np.ndarray | None:
        """Median platform velocity (vx, vy) over the last frames, m/s; None before two measured frames."""
        return np.median(np.asarray(self.velocities), axis=0) if self.velocities else None

    def bird_view(self, image: np.ndarray) -> np.ndarray:
        if image.ndim != 3 or image.shape[2] < 3:
            gray = image if image.ndim == 2 else image[:, :, 0]
        else:
            gray = cv2.cvtColor(np.ascontiguousarray(image[:, :, :3]), cv2.COLOR_RGB2GRAY)
        view = cv2.warpPerspective(
            gray,
            self._image_from_view,
            self.size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return view.astype(np.float64)

    def process(self, image: np.ndarray, stamp: float) -> np.ndarray | None:
        """The platform's displacement (dx, dy) since the previous frame (m, base_link), or None (first frame,
        weak correlation, implausible shift: then the travel is extrapolated with the median velocity)."""
        if not np.isfinite(stamp):
            raise InvalidInputError("stamp must be finite")
        view = self.bird_view(image)
        prev, self._prev = self._prev, (stamp, view)
        if prev is None:
            return None
        dt = stamp - prev[0]
        if dt <= 0:
            self.reset()
            self._prev = (stamp, view)
            return None
        (di, dj), response = cv2.phaseCorrelate(prev[1], view, self._window)
        self.last_response = float(response)
        # The ground moved by (di, dj) view pixels: i is base -y, j is base -x; the platform moved the other way.
        moved = np.array([dj, di]) * self.config.resolution
        ok = response >= self.config.min_response and np.linalg.norm(moved) <= self.config.max_speed * dt
        if not ok:
            v = self.velocity
            if v is not None:
                self.travel = self.travel + v * dt
            return None
        self.travel = self.travel + moved
        self.velocities.append(moved / dt)
        return moved
