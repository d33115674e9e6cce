"""Leaf-shaped planar targets and their projection into a camera: the scene geometry shared by the simulator,
the offline paper reproduction and the tests.

A leaf is a planar polygon (irregular ovate outline with a pointed tip and serrations), defined in its own plane
with its area centroid at the origin, placed in the world by a pose (position of the centroid, yaw, and a small
tilt). Its diameter d is that of the enclosing circle centred on the centroid (the paper's definition).
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import transforms as tf
from .camera import PinholeCamera
from .errors import InvalidInputError, require_finite
from .moments import ImageMoments, polygon_moments

SUBPIXEL_BITS = 4  # cv2.fillPoly fixed-point precision: 1/16 px


def leaf_outline(
    diameter: float, rng: np.random.Generator | None = None, n_vertices: int = 160, width_ratio=(0.55, 0.75)
) -> np.ndarray:
    """(N, 2) outline in metres, counter-clockwise, area centroid at the origin, enclosing diameter `diameter`.

    Polar shape: an ovate body (cos θ term makes one end broad, the other pointed; its width / length drawn
    uniformly in `width_ratio`), a random low-order wobble, and fine serration, so the silhouette is never a disc
    or an ellipse.
    """
    if not diameter > 0:
        raise InvalidInputError(f"leaf diameter must be positive, got {diameter}")
    rng = rng or np.random.default_rng(0)
    theta = np.linspace(0.0, 2.0 * np.pi, n_vertices, endpoint=False)
    elong = rng.uniform(*width_ratio)  # width/length
    wobble = sum(rng.uniform(-0.04, 0.04) * np.cos(k * theta + rng.uniform(0, 2 * np.pi)) for k in (2, 3, 4))
    serration = rng.uniform(0.01, 0.025) * np.abs(np.sin(rng.integers(9, 15) * theta))
    r = (1.0 + 0.22 * np.cos(theta)) * (1.0 + wobble) * (1.0 - serration)
    # The tip: sharpen the narrow end (θ = π) into a point.
    r *= 1.0 + 0.18 * np.exp(-(((theta - np.pi) / 0.35) ** 2))
    pts = np.stack([r * np.cos(theta), elong * r * np.sin(theta)], axis=1)
    m = polygon_moments(pts)
    pts -= np.array(m.centroid)
    pts *= (diameter / 2.0) / np.max(np.linalg.norm(pts, axis=1))
    return pts


def enclosing_diameter(outline: np.ndarray) -> float:
    """Diameter of the smallest circle centred on the area centroid that holds the outline."""
    c = np.array(polygon_moments(outline).centroid)
    return float(2.0 * np.max(np.linalg.norm(outline - c, axis=1)))


@dataclass
class Leaf:
    """A planar leaf: outline in its plane, pose of its centroid in the world (odom) frame."""

    outline: np.ndarray
    position: np.ndarray  # centroid (x, y, z) in metres
    yaw: float = 0.0
    roll: float = 0.0  # tilt of the leaf plane
    pitch: float = 0.0
    color: tuple = (40, 150, 40)  # RGB, used by renderers
    leaf_id: int = 0
    diameter: float = field(init=False)

    def __post_init__(self):
        self.outline = np.asarray(self.outline, dtype=float)
        self.position = np.asarray(self.position, dtype=float)
        require_finite("leaf position", self.position)
        self.diameter = enclosing_diameter(self.outline)

    @property
    def pose(self) -> np.ndarray:
        return tf.make_transform(tf.rpy_matrix(self.roll, self.pitch, self.yaw), self.position)

    def world_polygon(self, world_from_frame: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) vertices in the world; `world_from_frame` moves the whole leaf (e.g. a platform-fixed row)."""
        local = np.hstack([self.outline, np.zeros((len(self.outline), 1))])
        T = self.pose if world_from_frame is None else world_from_frame @ self.pose
        return tf.apply(T, local)


def project_polygon(camera: PinholeCamera, world_from_camera: np.ndarray, polygon_world: np.ndarray) -> np.ndarray:
    """Pixels of world points seen by a camera whose optical-frame pose in the world is `world_from_camera`."""
    cam_pts = tf.apply(tf.invert(world_from_camera), polygon_world)
    return camera.project(cam_pts)


def projected_moments(camera: PinholeCamera, world_from_camera: np.ndarray, polygon_world: np.ndarray) -> ImageMoments:
    """Exact image moments of a planar polygon (a plane projects to a polygon): the ground truth for features."""
    return polygon_moments(project_polygon(camera, world_from_camera, polygon_world))


def inset_polygon(vertices: np.ndarray, distance: float) -> np.ndarray:
    """Move every vertex `distance` px inwards along its vertex normal (either winding)."""
    p = np.asarray(vertices, dtype=float)
    x, y = p[:, 0], p[:, 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if abs(signed_area) < 4.0:  # a few pixels: insetting could turn it inside out
        return p
    edges = np.roll(p, -1, axis=0) - p
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # outward for a positive signed area
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if signed_area < 0:
        normals = -normals
    vertex_normals = normals + np.roll(normals, 1, axis=0)
    vertex_normals /= np.maximum(np.linalg.norm(vertex_normals, axis=1, keepdims=True), 1e-12)
    return p - distance * vertex_normals


def fill_polygons(image: np.ndarray, polygons_px: list, color) -> None:
    """Fill (N, 2) pixel polygons into `image` in place, with sub-pixel vertex precision.

    cv2.fillPoly also fills every pixel the outline crosses, which puts the silhouette about half a pixel outside
    the true outline (+3.5 % area on a 60 px leaf). Insetting the outline by half a pixel first removes that bias:
    the filled area then matches the polygon's to well under 1 %, and the features its exact moments.
    """
    scale = float(1 << SUBPIXEL_BITS)
    pts = [np.round(inset_polygon(p, 0.5) * scale).astype(np.int32) for p in polygons_px]
    cv2.fillPoly(image, pts, color, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)


def render_mask(camera: PinholeCamera, world_from_camera: np.ndarray, polygons_world: list) -> np.ndarray:
    """Binary uint8 mask (0/255) of the polygons as the camera sees them; parts behind the camera raise."""
    mask = np.zeros((camera.height, camera.width), np.uint8)
    fill_polygons(mask, [project_polygon(camera, world_from_camera, p) for p in polygons_world], 255)
    return mask
