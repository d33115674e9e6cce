"""The spray task's memory of the crops (no ROS): where each is, how long it stays reachable, which is next.

Crops come from the scene camera (positions in base_link, diameters). Once a crop has passed under the robot the
scene camera no longer sees it, so the task keeps its own memory and predicts each crop's position from the last
sighting and the platform velocity (crops are fixed on the ground: they move at −v_platform in base_link).

A crop is started only with `min_window_time` left in its reachable window (the stretch of the row where the
nozzle reaches its spray pose with every joint `joint_margin` inside its range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm_bridge import ArmOnRobot
from .targeting import HEIGHT_FACTOR
from .task_config import TaskConfig

REASSIGNED = "re-assigned to another arm"  # the outcome of a crop the crop scheduler gave to another arm


@dataclass
class CropMemory:
    crop_id: int
    position: np.ndarray  # base_link, at `stamp`
    diameter: float
    stamp: float
    outcome: str | None = None  # None: still to do; "sprayed" or "aborted: <reason>"

    def predicted(self, t: float, v_platform: np.ndarray) -> np.ndarray:
        return self.position - np.asarray(v_platform) * (t - self.stamp)


class Crops:
    """The crops seen so far (`by_id`), their reachable windows, and the outcomes of those finished."""

    def __init__(self, cfg: TaskConfig, robot_arm: ArmOnRobot, tool_yaw: float, height_factor: float = HEIGHT_FACTOR):
        self.cfg, self.robot_arm = cfg, robot_arm
        self.height_factor = height_factor  # the spray height h − h1 = height_factor·d (2.8, or a taught pose's)
        self.tool_yaw = tool_yaw  # heading of the tool in the arm frame, held through the run (dof = 3)
        self.by_id: dict[int, CropMemory] = {}
        self.outcomes: list = []  # (crop_id, outcome, t)

    def update(self, crops, stamp: float, complete: bool = False) -> None:
        """crops: iterable of (id, position (3, base_link), diameter) seen by the scene camera at `stamp`.

        `complete`: the list is every crop this arm is to spray (the crop scheduler's share, on a robot of several
        arms), so a remembered crop still to do that is missing from it went to another arm: it is finished
        (REASSIGNED) and never selected again. Off for the scene camera's own list, which holds only the crops in
        view."""
        crops = list(crops)
        if complete:
            listed = {int(c[0]) for c in crops}
            for cid, mem in self.by_id.items():
                if mem.outcome is None and cid not in listed:
                    self.finish(cid, REASSIGNED, stamp)
        for cid, pos, diam in crops:
            pos = np.asarray(pos, dtype=float)
            if not np.all(np.isfinite(pos)):
                continue
            mem = self.by_id.get(int(cid))
            d = float(diam) if np.isfinite(diam) and diam > 0 else self.cfg.default_diameter
            if mem is None:
                self.by_id[int(cid)] = CropMemory(int(cid), pos, d, stamp)
            elif stamp >= mem.stamp:
                mem.position, mem.diameter, mem.stamp = pos, d, stamp

    def finish(self, crop_id: int, outcome: str, t: float) -> None:
        """Record the crop's outcome (the first one counts): it is never selected again."""
        crop = self.by_id.get(crop_id)
        if crop is not None and crop.outcome is None:
            crop.outcome = outcome
            self.outcomes.append((crop_id, outcome, t))

    def window(self, crop: CropMemory):
        """(x_min, x_max) in base_link of the crop's reachable stretch at its spray height (None: none)."""
        z_nozzle = crop.position[2] + self.height_factor * crop.diameter
        return self.robot_arm.reachable_window(crop.position[1], z_nozzle, self.tool_yaw, self.cfg.joint_margin)

    def time_left(self, crop: CropMemory, t: float, v_platform, q=None) -> float:
        """Seconds until the crop's spray pose leaves the reachable window (inf if the platform is still).

        With `q` (the arm is tracking the leaf) the nozzle's own position stands for the crop's: the eye-in-hand
        camera has it under the nozzle, more precisely than the scene camera's prediction."""
        window = self.window(crop)
        if window is None:
            return -np.inf
        x = crop.predicted(t, v_platform)[0] if q is None else self.robot_arm.nozzle_in_base(q)[0, 3]
        vx = float(v_platform[0])
        if vx <= 1e-3:
            return np.inf if x >= window[0] else -np.inf
        return (x - window[0]) / vx

    def select(self, t: float, v_platform, exclude: int | None = None) -> CropMemory | None:
        """The next crop to spray: of those still to do with at least `min_window_time` left in their window, the
        one with the smallest x (the first to pass under the arm); None if none."""
        best = None
        for cid in [c for c, m in self.by_id.items() if t - m.stamp > self.cfg.forget_after]:
            if self.by_id[cid].outcome is not None or self.time_left(self.by_id[cid], t, v_platform) < -5.0:
                del self.by_id[cid]  # long gone: keep the memory bounded
        for crop in self.by_id.values():
            if crop.outcome is not None or crop.crop_id == exclude:
                continue
            left = self.time_left(crop, t, v_platform)
            if left < self.cfg.min_window_time:
                continue
            x = crop.predicted(t, v_platform)[0]
            if best is None or x < best[0]:
                best = (x, crop)
        return None if best is None else best[1]
