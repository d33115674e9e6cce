"""The targeting rules of one leaf (no ROS): its desired features s*, and when the servo is close enough to spray.

s* puts the nozzle over the leaf's centroid at the paper's height h − h1 = 2.8 d (`desired_features`; a taught
spray pose, `SprayPose` from `teach.py`'s file, replaces the nozzle's offset and the 2.8), with the
leaf's shape ratio and diameter learnt over its first valid frames and then held (`Targeting.s_star`). The spray
starts once the centroid is within `converge_px` of s* (`converge_px_hurried` late in the window), the size within
`converge_size`, and the centroid no longer swinging through s* (`converge_rate_px`); or once the error has
settled within the spray's own tolerances (`Targeting.ready`). PLANNER_DECISIONS.md §8.1 and §9.4 have the figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core.arm_model import NOZZLE_IN_CAMERA
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError

from .potential_field import feature_error
from .task_config import TaskConfig

HEIGHT_FACTOR = 2.8  # the paper's nozzle height above the leaf: h − h1 = 2.8 d
SPRAY_TOLERANCE = 0.1  # the spot within 0.1 d of the centroid: an effective spray (docs/PAPER.md, Table 1)
HEIGHT_TOLERANCE = 0.05  # the nozzle height within 5 % of h


@dataclass(frozen=True)
class SprayPose:
    """Where the nozzle is at the spray: over the leaf's centroid at `height_factor`·d above it; `nozzle_xy` (m) is
    the nozzle's (x, y) in hand_camera_optical, the point the centroid must be imaged under. The computed pose
    (`COMPUTED_POSE`) is the URDF's nozzle at the paper's 2.8 d; a taught one comes from `teach.TaughtSStar.pose`."""

    nozzle_xy: tuple = (float(NOZZLE_IN_CAMERA[0]), float(NOZZLE_IN_CAMERA[1]))
    height_factor: float = HEIGHT_FACTOR

    def __post_init__(self):
        if not (np.all(np.isfinite(self.nozzle_xy)) and len(self.nozzle_xy) == 2):
            raise InvalidInputError(f"spray pose: nozzle_xy must be 2 finite values, got {self.nozzle_xy}")
        if not (np.isfinite(self.height_factor) and self.height_factor > 0):
            raise InvalidInputError(f"spray pose: height factor must be > 0, got {self.height_factor}")


COMPUTED_POSE = SprayPose()


def desired_features(
    camera: PinholeCamera, diameter: float, shape_ratio: float, pose: SprayPose = COMPUTED_POSE
) -> np.ndarray:
    """s* that puts the nozzle over the leaf's centroid at h − h1 = k·d (k = `pose.height_factor`, the paper's 2.8).

    At that height the camera (level with the nozzle: NOZZLE_IN_CAMERA's z is 0) sees the leaf at depth Z* = k·d,
    and the spot under the nozzle is imaged at (cx + fx·nx/Z*, cy + fy·ny/Z*), (nx, ny) the nozzle in the optical
    frame (`pose.nozzle_xy`). For the size, the leaf's enclosing diameter then images as fx·d/Z* = fx/k px whatever
    the leaf's size, so with the measured, scale-free ratio s3/d_px of this leaf, s3* = ratio·fx/k: the height
    follows the leaf's own diameter, not an average shape (the paper's fixed s3* assumes every leaf has the same
    shape).
    """
    if not diameter > 0 or not shape_ratio > 0:
        raise InvalidInputError(f"diameter and shape ratio must be positive ({diameter}, {shape_ratio})")
    k = pose.height_factor
    z = k * diameter
    return np.array(
        [
            camera.cx + camera.fx * pose.nozzle_xy[0] / z,
            camera.cy + camera.fy * pose.nozzle_xy[1] / z,
            shape_ratio * camera.fx / k,
        ]
    )


class Targeting:
    """What the task learns of one leaf while it servoes on it, and the test that starts its spray.

    One per crop (made anew when a crop is finished; a leaf lost and re-acquired keeps it). It is fed only whole
    leaf blobs: a blob cut by the image border never reaches the servo."""

    def __init__(self, cfg: TaskConfig, camera: PinholeCamera, pose: SprayPose = COMPUTED_POSE):
        self.cfg, self.camera, self.pose = cfg, camera, pose
        self.shape_ratio: float | None = None  # s3/d_px, averaged over the first `shape_frames` frames
        self.frames = 0  # frames averaged so far
        self.diameter: float | None = None  # the d that sets s*
        self.hand_diameter: float | None = None  # the eye-in-hand camera's d, averaged
        self.errors: list = []  # the centroid's error (px) of each servo frame in TARGET and SPRAY
        self.good_frames = 0  # consecutive frames within the tolerances

    def s_star(self, s, enclosing_diameter: float, crop_diameter: float, z_above: float) -> np.ndarray:
        """s* for this leaf, from its features `s` and enclosing diameter (px), the scene camera's diameter (m) and
        the camera's height above the leaf (m).

        The shape ratio s3/d_px is averaged over the first valid frames, and the diameter d too: the scene camera's
        (4 % RMS off) blended with the hand camera's d_px·(z_camera − z_leaf)/fx over the same frames (2.7 % RMS,
        z_leaf from the parallax): d sets the spray depth 2.8 d (k·d), and the nozzle's image point moves by
        fx·|n|/Z·Δd/d ≈ 4-8 px per 4 % of d. Then held, so the plan's goal does not wander."""
        if self.diameter is None:
            self.diameter = crop_diameter
        if self.frames < self.cfg.shape_frames:
            self._average(s[2] / enclosing_diameter, enclosing_diameter, crop_diameter, z_above)
        if self.shape_ratio is None:
            self.shape_ratio = s[2] / enclosing_diameter
        return desired_features(self.camera, self.diameter, self.shape_ratio, self.pose)

    def _average(self, ratio: float, enclosing_diameter: float, crop_diameter: float, z_above: float) -> None:
        n = self.frames
        self.shape_ratio = ratio if n == 0 else (n * self.shape_ratio + ratio) / (n + 1)
        w = self.cfg.hand_diameter_weight
        if w > 0 and z_above > 0:
            d_hand = enclosing_diameter * z_above / self.camera.fx
            self.hand_diameter = (
                d_hand if n == 0 or self.hand_diameter is None else (n * self.hand_diameter + d_hand) / (n + 1)
            )
            self.diameter = (1.0 - w) * crop_diameter + w * self.hand_diameter
        self.frames += 1

    def depth(self, enclosing_diameter: float) -> float:
        """The leaf's depth (m) from its imaged diameter and the d of s*."""
        return self.camera.fx * self.diameter / enclosing_diameter

    def observe(self, s, s_star) -> None:
        """A servo frame that is not a TARGET one (the spray's): its error joins the history the tests look back
        over, so that after a spray is cut short the stopping (or rate) test measures the centroid's motion from
        the last frame, not from the one before the spray started."""
        self.errors.append(feature_error(s, s_star)[:2].copy())

    def ready(self, s, s_star, time_left: float, braking_px: float = 0.0) -> str | None:
        """Whether this TARGET frame starts the spray: its reason ("converged ..." or "settled ...", with the
        error), or None. `time_left`: s until the crop leaves its reachable window (the hurried tolerance);
        `braking_px`: px per frame² the arm brakes the centroid's motion at (the stopping test; 0: the rate test)."""
        err = feature_error(s, s_star)
        converged = self._converged(err, s_star, time_left, braking_px)
        self.good_frames = self.good_frames + 1 if converged else 0
        self.errors.append(err[:2].copy())
        why = "converged"
        if self._settled(err, s_star) and not converged:
            self.good_frames = self.cfg.converge_frames
            why = "settled"
        if self.good_frames < self.cfg.converge_frames:
            return None
        return f"{why} (error {err[0]:+.1f}, {err[1]:+.1f} px, size {err[2]:+.1f} px)"

    def _converged(self, err, s_star, time_left: float, braking_px: float = 0.0) -> bool:
        cfg = self.cfg
        tol_px = cfg.converge_px
        if cfg.converge_px_hurried > 0 and time_left < cfg.spray_duration + cfg.hurry_time:
            tol_px = max(tol_px, cfg.converge_px_hurried)
        converged = np.max(np.abs(err[:2])) < tol_px and abs(err[2]) < cfg.converge_size * s_star[2]
        if converged and braking_px > 0 and self.errors:
            # where the centroid comes to rest if the arm brakes its motion now: within the tolerance too (an
            # error swinging through zero stops far beyond it)
            rate = err[:2] - self.errors[-1]
            converged = bool(np.max(np.abs(err[:2] + rate * np.abs(rate) / (2.0 * braking_px))) < tol_px)
        elif converged and cfg.converge_rate_px > 0 and self.errors:  # an error swinging through zero: no
            converged = bool(np.max(np.abs(err[:2] - self.errors[-1])) < cfg.converge_rate_px)
        return converged

    def _settled(self, err, s_star) -> bool:
        """The servo has done what it can (the baseline's steady lag, a leaf held off by a constraint): the error
        has stopped changing, within the spray's tolerances (no rule opens the nozzle where the spray could not be
        effective)."""
        cfg = self.cfg
        recent = self.errors[-cfg.settle_frames :]
        settle_px = cfg.settle_max_px or SPRAY_TOLERANCE * self.camera.fx / self.pose.height_factor
        return bool(
            len(recent) == cfg.settle_frames
            and np.all(np.isfinite(recent))
            and np.max(np.abs(np.diff(recent, axis=0))) < cfg.settle_rate_px
            and np.max(np.abs(recent[-1])) < settle_px
            and abs(err[2]) < HEIGHT_TOLERANCE * s_star[2]
        )
