"""Spray effectiveness from ground truth, as the paper judges it (Table 1; docs/PAPER.md "Prototype experiment").

A leaf is sprayed effectively when it gets one continuous spray of the whole 0.5 s during which the spot (where the
spray line meets the leaf plane) stays within 0.1·d of the leaf's centroid and the nozzle height within 5 % of
h = h1 + 2.8 d. Sprays are not added up: two sprays of 0.3 s are two sprays cut short. A leaf that is never
sprayed counts as ineffective. No ROS here: the in-process loop feeds it the simulator's truth directly, the ROS
evaluator feeds it the /sim/truth topics.

The truth is sampled (30 Hz): each sample's nozzle state and errors hold until the next sample, so a spray of n
open samples lasts n sample periods, and a spray that really lasted 0.5 s covers at least 15 samples at 30 Hz; the
judgement is exact to one sample period (a spray of 0.467-0.5 s may cover 15 samples too).
"""

from dataclasses import dataclass, field

import numpy as np

HORIZONTAL_TOLERANCE = 0.10  # of d
HEIGHT_TOLERANCE = 0.05  # of h
DURATION_EPS = 1e-6  # s: n sample periods summed in floating point may fall short of 0.5 s by rounding


@dataclass
class Spray:
    """One continuous spray of a leaf: its duration and its worst errors."""

    duration: float = 0.0
    max_horizontal: float = 0.0  # |spot − centroid| / d
    max_height: float = 0.0  # |height − h| / h

    def complete(self, spray_duration: float) -> bool:
        return self.duration >= spray_duration - DURATION_EPS

    def on_target(self) -> bool:
        return self.max_horizontal <= HORIZONTAL_TOLERANCE and self.max_height <= HEIGHT_TOLERANCE


@dataclass
class LeafSpray:
    leaf_id: int
    diameter: float
    desired_height: float
    spray_time: float = 0.0  # s the nozzle was open over this leaf, all sprays together (reported, not judged)
    sprays: int = 0
    max_horizontal: float = 0.0  # max |spot − centroid| / d while open, over all sprays (reported)
    max_height: float = 0.0  # max |height − h| / h while open, over all sprays (reported)
    samples: int = 0
    reason: str = ""  # why it is not effective, when it is not (filled by `results`)
    spray_log: list[Spray] = field(default_factory=list, repr=False)  # each continuous spray, in order

    @property
    def longest_spray(self) -> float:
        return max((sp.duration for sp in self.spray_log), default=0.0)

    def effective(self, spray_duration: float) -> bool:
        """One continuous spray of the whole duration, on target all through it."""
        return any(sp.complete(spray_duration) and sp.on_target() for sp in self.spray_log)


class SprayEvaluator:
    """Feed it truth samples in time order: (t, nozzle open?, leaf id the spray line meets, |spot − centroid|/d,
    (nozzle height − h)/h); it attributes each open interval to that leaf. Several nozzles (one per arm): each
    sample names its `nozzle`, whose intervals are followed on their own (two arms never share a leaf at once)."""

    def __init__(self, leaves, spray_duration: float = 0.5):
        """leaves: iterable of (leaf_id, diameter d, desired nozzle height h)."""
        self.leaves = {int(i): LeafSpray(int(i), float(d), float(h)) for i, d, h in leaves}
        self.spray_duration = spray_duration
        self._last_t: dict = {}  # per nozzle: the time of its last sample
        self._open_leaf: dict = {}  # per nozzle: the leaf its open spray meets, or None
        self._spray: dict = {}  # per nozzle: its open Spray of that leaf

    def sample(
        self, t: float, nozzle_open: bool, leaf_id: int, horizontal: float, height: float, nozzle: int = 0
    ) -> None:
        open_leaf, last_t = self._open_leaf.get(nozzle), self._last_t.get(nozzle)
        if open_leaf is not None and last_t is not None:  # the previous sample held until now
            dt = max(0.0, t - last_t)
            self._spray[nozzle].duration += dt
            self.leaves[open_leaf].spray_time += dt
        self._last_t[nozzle] = t
        leaf = self.leaves.get(int(leaf_id)) if nozzle_open else None
        if leaf is None:  # closed, or the spray line meets no leaf: any spray ends here
            self._open_leaf[nozzle] = None
            return
        if open_leaf != leaf.leaf_id:
            leaf.sprays += 1
            leaf.spray_log.append(Spray())
            self._open_leaf[nozzle], self._spray[nozzle] = leaf.leaf_id, leaf.spray_log[-1]
        horizontal = abs(horizontal) if np.isfinite(horizontal) else np.inf
        height = abs(height) if np.isfinite(height) else np.inf
        spray = self._spray[nozzle]
        spray.max_horizontal = max(spray.max_horizontal, horizontal)
        spray.max_height = max(spray.max_height, height)
        leaf.samples += 1
        leaf.max_horizontal = max(leaf.max_horizontal, horizontal)
        leaf.max_height = max(leaf.max_height, height)

    def results(self, task_reasons: dict | None = None) -> list[LeafSpray]:
        """Per leaf, with `reason` explaining each ineffective one (the task's own reason when it gave one)."""
        task_reasons = task_reasons or {}
        out = []
        for leaf in self.leaves.values():
            if leaf.effective(self.spray_duration):
                leaf.reason = ""
            elif leaf.samples == 0:
                leaf.reason = task_reasons.get(leaf.leaf_id, "never sprayed")
            elif not any(sp.complete(self.spray_duration) for sp in leaf.spray_log):
                leaf.reason = task_reasons.get(
                    leaf.leaf_id, f"spray cut short (longest {leaf.longest_spray:.2f} s of {self.spray_duration:.2f})"
                )
            else:  # complete sprays, none on target: the best of them says why
                best = min(
                    (sp for sp in leaf.spray_log if sp.complete(self.spray_duration)),
                    key=lambda sp: (sp.max_horizontal / HORIZONTAL_TOLERANCE, sp.max_height),
                )
                if best.max_horizontal > HORIZONTAL_TOLERANCE:
                    leaf.reason = f"spot off the centroid ({best.max_horizontal:.2f} d)"
                else:
                    leaf.reason = f"nozzle height off ({best.max_height:.1%} of h)"
            out.append(leaf)
        return out


@dataclass
class ConstraintWatch:
    """What the constraints are for, counted per hand frame: the tracked leaf leaving the view (lost, or onto the
    image border) while it is targeted or sprayed, after it was in view (a leaf that enters at the border is no
    loss), and a constrained joint entering the band of width `joint_band` at its limit (the potential field's
    eq. 12 band). Each counts entries (a stretch of frames counts once)."""

    joint_band: float
    fov_losses: int = 0
    joint_approaches: int = 0
    min_joint_margin: float = np.inf  # rad, the closest any constrained joint came to its limit
    _was_in_view: bool = field(default=False, repr=False)  # the last frame: engaged and in view
    _near_limit: bool = field(default=False, repr=False)

    def frame(self, engaged: bool, in_view: bool, joint_margins) -> None:
        """engaged: a leaf targeted or sprayed; in_view: its features valid and off the border; joint_margins:
        each constrained joint's distance to its nearest limit (rad)."""
        self.fov_losses += engaged and not in_view and self._was_in_view
        self._was_in_view = engaged and in_view
        margin = float(np.min(joint_margins))
        self.min_joint_margin = min(self.min_joint_margin, margin)
        near = margin < self.joint_band
        self.joint_approaches += near and not self._near_limit
        self._near_limit = near


def summarize(results: list[LeafSpray], spray_duration: float = 0.5) -> dict:
    n = len(results)
    eff = sum(r.effective(spray_duration) for r in results)
    sprayed = [r for r in results if r.samples > 0]
    return {
        "leaves": n,
        "effective": eff,
        "effective_rate": eff / n if n else float("nan"),
        "sprayed": len(sprayed),
        "mean_horizontal": float(np.mean([r.max_horizontal for r in sprayed])) if sprayed else float("nan"),
        "worst_horizontal": float(np.max([r.max_horizontal for r in sprayed])) if sprayed else float("nan"),
        "mean_height": float(np.mean([r.max_height for r in sprayed])) if sprayed else float("nan"),
        "worst_height": float(np.max([r.max_height for r in sprayed])) if sprayed else float("nan"),
    }
