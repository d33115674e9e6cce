"""The crop row (leaves in odom) and the spray geometry: where the spray meets a leaf, the height rule.

A `CropLeaf` is a `spray_core.scene.Leaf` plus its canopy height h1 (the height of its centroid above the
ground) and the desired nozzle height h = h1 + 2.8 d (paper, docs/PAPER.md). No ROS import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core.errors import InvalidInputError
from spray_core.scene import Leaf, leaf_outline

from .scenario import Scenario

HEIGHT_GAIN = 2.8  # paper: nozzle height h = h1 + 2.8 d


@dataclass
class CropLeaf:
    leaf: Leaf
    canopy_height: float  # h1, m (= leaf centroid z in odom; the ground is z = 0)

    @property
    def leaf_id(self) -> int:
        return self.leaf.leaf_id

    @property
    def diameter(self) -> float:
        return self.leaf.diameter

    @property
    def desired_nozzle_height(self) -> float:
        return self.canopy_height + HEIGHT_GAIN * self.leaf.diameter

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the leaf plane in odom (pointing up)."""
        return self.leaf.pose[:3, 2]


def make_row(scenario: Scenario) -> list[CropLeaf]:
    """The leaves of the scenario's row, deterministic from the seed."""
    cfg = scenario.row
    rng = scenario.rng("row")
    n = int(cfg["num_leaves"])
    gaps = rng.uniform(*cfg["spacing"], size=n)
    gaps[0] = 0.0
    xs = float(cfg["first_leaf_x"]) + np.cumsum(gaps)
    offsets = rng.uniform(*cfg["lateral_offset"], size=n)
    if cfg["lateral_mode"] == "alternating":
        signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.choice([-1.0, 1.0])
    else:
        signs = rng.choice([-1.0, 1.0], size=n)
    ys = float(cfg["row_y"]) + signs * offsets
    diameters = rng.uniform(*cfg["diameter"], size=n)
    heights = rng.uniform(*cfg["canopy_height"], size=n)
    tilt = float(cfg["max_tilt"])
    base = np.asarray(cfg["leaf_color"], float)
    jitter = float(cfg["leaf_color_jitter"])
    leaves = []
    for i in range(n):
        outline = leaf_outline(float(diameters[i]), rng, width_ratio=cfg["leaf_width_ratio"])
        color = tuple(int(c) for c in np.clip(base + rng.uniform(-jitter, jitter, 3), 0, 255))
        leaf = Leaf(
            outline=outline,
            position=np.array([xs[i], ys[i], heights[i]]),
            yaw=float(rng.uniform(-np.pi, np.pi)),
            roll=float(rng.uniform(-tilt, tilt)),
            pitch=float(rng.uniform(-tilt, tilt)),
            color=color,
            leaf_id=i,
        )
        leaves.append(CropLeaf(leaf, float(heights[i])))
    return leaves


def nearest_leaf(leaves: list[CropLeaf], point) -> CropLeaf:
    """The leaf whose centroid is horizontally nearest to `point` (odom)."""
    if not leaves:
        raise InvalidInputError("no leaves")
    p = np.asarray(point, float)
    d = [np.hypot(*(lf.leaf.position[:2] - p[:2])) for lf in leaves]
    return leaves[int(np.argmin(d))]


def ray_plane_intersection(origin, direction, plane_point, plane_normal) -> np.ndarray:
    """Point where the ray origin + s*direction (s >= 0) meets the plane; raises if parallel or behind."""
    o, a = np.asarray(origin, float), np.asarray(direction, float)
    p0, n = np.asarray(plane_point, float), np.asarray(plane_normal, float)
    denom = float(a @ n)
    if abs(denom) < 1e-9:
        raise InvalidInputError("spray direction is parallel to the leaf plane")
    s = float((p0 - o) @ n) / denom
    if s < 0.0:
        raise InvalidInputError("the leaf plane is behind the nozzle (above it)")
    return o + s * a


@dataclass(frozen=True)
class SprayTruth:
    leaf_id: int
    spot: np.ndarray  # odom point where the spray axis meets the nearest leaf's plane
    distance: float  # horizontal distance spot -> that leaf's centroid (m)
    diameter: float  # d of that leaf
    nozzle_position: np.ndarray  # odom
    nozzle_height: float  # above the ground (odom z)
    desired_height: float  # h = h1 + 2.8 d of that leaf
    valid: bool  # False when the leaf plane is not below the nozzle (spot undefined: NaN)

    @property
    def relative_distance(self) -> float:
        return self.distance / self.diameter

    @property
    def relative_height_error(self) -> float:
        return (self.nozzle_height - self.desired_height) / self.desired_height


def spray_truth(leaves: list[CropLeaf], world_from_nozzle: np.ndarray) -> SprayTruth:
    """Spray ground truth for the nozzle pose: the spray is the nozzle's z axis (down when the platform is
    level; it tilts with the platform's jolts), like the paper's laser pointer."""
    p = world_from_nozzle[:3, 3]
    axis = world_from_nozzle[:3, 2]
    leaf = nearest_leaf(leaves, p)
    try:
        spot = ray_plane_intersection(p, axis, leaf.leaf.position, leaf.normal)
        dist = float(np.hypot(*(spot[:2] - leaf.leaf.position[:2])))
        valid = True
    except InvalidInputError:
        spot, dist, valid = np.full(3, np.nan), float("nan"), False
    return SprayTruth(leaf.leaf_id, spot, dist, leaf.diameter, p.copy(), float(p[2]), leaf.desired_nozzle_height, valid)
