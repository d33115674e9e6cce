"""How late each camera stamps its images (no ROS): both delays estimated online from the leaves themselves.

A camera driver that stamps an image at readout or on arrival rather than at exposure shows the world as it was
some tens of ms before the stamp. At 0.275 m/s, 30 ms is 8 mm, 0.2 d: the rendezvous met the leaf's ghost, the
servo took over closing at 0.2 m/s and overshot by 30 px. Told both delays, the closed loop sprayed 46 of 50
leaves under "sensing latency +30 ms" instead of 33 (the default rows: 47); these estimates stand in for being told.

Hand camera (`HandDelay`). A leaf lies still on the ground, so its centroid back-projected from where the camera
was when the image was exposed lands on one ground point however the camera moves; back-projected from where the
camera was at a wrong time, the point moves with the camera's own motion over the ground. The delay is the
candidate τ whose ground points of each leaf spread the least, summed over the leaves seen (the camera closes on
each leaf at 0.1-0.2 m/s over the ground before the spray: 10 ms wrong is 1-2 mm of spread per frame).

Scene camera (`SceneDelay`). Its crop positions are where the crops were τ_s before the stamp: v·τ_s further up
the row (crops move at −v in base_link). The hand camera's first whole view of each leaf measures that offset
against the crop memory's prediction; τ_s is the median of the delays the last leaves imply.
"""

from __future__ import annotations

from collections import deque

import numpy as np

DELAY_STEP = 0.0025  # s, the hand delay's candidates


class HandDelay:
    """The hand camera's delay from exposure to stamp, from the spread of each leaf's ground points."""

    def __init__(self, max_delay: float = 0.1, min_leaves: int = 1, min_frames: int = 5):
        self.candidates = np.arange(0.0, max_delay + 1e-9, DELAY_STEP)
        self.min_leaves, self.min_frames = min_leaves, min_frames
        self.cost = np.zeros(len(self.candidates))  # m², summed over the leaves
        self.leaves = 0
        self._points: list[np.ndarray] = []  # this leaf's ground points, one (candidates, 2) array per frame

    def observe(self, ground_points) -> None:
        """One frame of the current leaf: its centroid's ground point (x, y) for each candidate delay."""
        points = np.asarray(ground_points, dtype=float)
        if points.shape != (len(self.candidates), 2) or not np.all(np.isfinite(points)):
            raise ValueError(f"need ({len(self.candidates)}, 2) finite ground points, got {points.shape}")
        self._points.append(points)

    def end_leaf(self) -> None:
        """The current leaf is done: its spread per candidate joins the cost (a leaf of too few frames says
        nothing)."""
        if len(self._points) >= self.min_frames:
            p = np.stack(self._points)  # (frames, candidates, 2)
            self.cost += np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=2), axis=0)
            self.leaves += 1
        self._points = []

    @property
    def estimate(self) -> float | None:
        """s, the candidate of least spread refined by a parabola through its neighbours; None before
        `min_leaves` leaves."""
        if self.leaves < self.min_leaves:
            return None
        i = int(np.argmin(self.cost))
        tau = float(self.candidates[i])
        if 0 < i < len(self.cost) - 1:
            c0, c1, c2 = self.cost[i - 1 : i + 2]
            curvature = c0 - 2.0 * c1 + c2
            if curvature > 0:
                tau += 0.5 * DELAY_STEP * (c0 - c2) / curvature
        return tau


class SceneDelay:
    """The scene camera's delay from exposure to stamp, from the offset along the row between where the crop
    memory predicts a leaf and where the hand camera sees it: the median of the delays the last leaves imply, so
    that one leaf mispredicted (a crop predicted long after the scene camera last saw it, the rear arm's of a robot
    of several) cannot carry it away."""

    def __init__(
        self,
        delay: float = 0.0,
        max_delay: float = 0.15,
        min_speed: float = 0.05,
        max_offset: float = 0.04,
        leaves: int = 9,
    ):
        self.delay, self.max_delay, self.min_speed, self.max_offset = float(delay), max_delay, min_speed, max_offset
        self._implied: deque = deque(maxlen=leaves)
        self.samples = 0

    def observe(self, offset_x: float, speed: float) -> None:
        """One leaf: predicted − measured x in base_link (m), with the current delay already applied to the
        crops' stamps, at the platform's `speed` (m/s). Too slow a platform says nothing; an offset beyond
        `max_offset` is no delay but a crop mispredicted, and is left out."""
        if not (np.isfinite(offset_x) and np.isfinite(speed)) or speed < self.min_speed:
            return
        if abs(offset_x) > self.max_offset:
            return
        self._implied.append(self.delay + offset_x / speed)
        self.samples += 1
        self.delay = float(np.clip(np.median(self._implied), 0.0, self.max_delay))
