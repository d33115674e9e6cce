"""The crops of one scene image on the canopy plane (the crop localizer's first step). No rclpy.

Segment the crops (segmentation.segment). For each blob that does not touch the image border, take its outer
contour (pushed half a pixel outward, to where the true outline lies between the boundary pixel centres and the
first background ones), back-project it onto the canopy plane z = canopy_height in base_link with the intrinsics
and the extrinsics base_link -> scene_camera_optical, and take the area centroid of that plane polygon as the
crop's position (exact for a flat horizontal leaf, no perspective bias) and twice the largest centroid-to-outline
distance as its diameter (the paper's enclosing circle around the centroid).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError, NoTargetError
from spray_core.moments import polygon_moments

from .segmentation import Blob, Segmentation, SegmentationConfig, refine_blob_mask, segment


def intersect_plane(
    camera: PinholeCamera, base_from_camera: np.ndarray, pixels: np.ndarray, plane_z: float
) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) points of their viewing rays on the horizontal plane z = plane_z (base_link).

    Rows whose ray does not hit the plane in front of the camera are NaN.
    """
    rays = camera.ray(pixels) @ base_from_camera[:3, :3].T
    origin = base_from_camera[:3, 3]
    dz = rays[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (plane_z - origin[2]) / dz
    bad = ~(np.abs(dz) > 1e-12) | ~(s > 0)
    pts = origin[None, :] + s[:, None] * rays
    pts[bad] = np.nan
    return pts


@dataclass(frozen=True)
class CropDetection:
    position: np.ndarray  # (x, y, z) on the canopy plane, base_link, m
    diameter: float  # enclosing-circle diameter, m
    pixel_centroid: tuple[float, float]
    area_px: float
    footprint: float  # ground size of one pixel at the crop, m (for the position uncertainty)


def blob_outline(
    image: np.ndarray,
    seg: Segmentation,
    blob: Blob,
    seg_config: SegmentationConfig | None,
    refine_full_resolution: bool,
) -> np.ndarray | None:
    """The blob's outer contour in full-image pixels, pushed half a (full-resolution) pixel outward from its
    centroid; None when it has none."""
    if seg.scale > 1 and refine_full_resolution:
        sub, x0, y0 = refine_blob_mask(image, seg, blob, seg_config)
        if sub is None:
            return None
        to_full, grow = (lambda c, _x=x0, _y=y0: c + np.array([_x, _y], float)), 0.5
    else:
        sub, x0, y0 = seg.blob_mask(blob)
        to_full, grow = (
            (lambda c, _x=x0, _y=y0: seg.to_full(c + np.array([_x, _y], float))),
            0.5 * seg.scale,
        )
    padded = cv2.copyMakeBorder(sub.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    contours, _ = cv2.findContours(padded, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=len).reshape(-1, 2).astype(float) - 1.0
    if len(contour) < 3:
        return None
    px = to_full(contour)
    radial = px - np.asarray(blob.centroid)
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    return px + grow * radial / np.maximum(norm, 1e-9)


def detect_crops(
    image: np.ndarray,
    camera: PinholeCamera,
    base_from_camera: np.ndarray,
    canopy_height: float,
    seg_config: SegmentationConfig | None = None,
    refine_full_resolution: bool = True,
) -> tuple[list[CropDetection], Segmentation]:
    """Crops of one scene image (blobs touching the border are left out: their centroid is biased).

    With a reduced-resolution segmentation (seg_config.scale > 1) and `refine_full_resolution`, each blob's
    outline is taken from a full-resolution re-segmentation of its bounding box
    (segmentation.refine_blob_mask).
    """
    if image.shape[0] != camera.height or image.shape[1] != camera.width:
        raise InvalidInputError(
            f"image is {image.shape[1]}x{image.shape[0]} but camera_info says {camera.width}x{camera.height}"
        )
    seg = segment(image, seg_config)
    out: list[CropDetection] = []
    for blob in seg.blobs:
        if blob.touches_border:
            continue
        px = blob_outline(image, seg, blob, seg_config, refine_full_resolution)
        if px is None:
            continue
        pts = intersect_plane(camera, base_from_camera, px, canopy_height)
        if not np.all(np.isfinite(pts)):
            continue  # part of the outline above the horizon: not on the canopy plane
        try:
            m = polygon_moments(pts[:, :2])
        except (NoTargetError, InvalidInputError):
            continue
        centre = np.array(m.centroid)
        diameter = 2.0 * float(np.max(np.linalg.norm(pts[:, :2] - centre, axis=1)))
        c_img = np.asarray(blob.centroid)
        c_ray = intersect_plane(camera, base_from_camera, np.array([c_img, c_img + [1.0, 0.0]]), canopy_height)
        footprint = float(np.linalg.norm(c_ray[1] - c_ray[0])) if np.all(np.isfinite(c_ray)) else float("nan")
        out.append(
            CropDetection(
                np.array([centre[0], centre[1], canopy_height]), diameter, blob.centroid, blob.area, footprint
            )
        )
    return out, seg
