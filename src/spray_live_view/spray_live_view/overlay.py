"""What is drawn on the hand image and the spray markers of the 3D view (no rclpy): plain shapes in pixels and
metres that the node turns into foxglove.ImageAnnotations and visualization_msgs/Marker.

On the hand image: s (the leaf's features: a circle of diameter s3 at (xg, yg), the equivalent disc, and its
orientation axis), s* (the plan's last previewed waypoint, the same drawing) and the image path s_1* ... s_K*
(/planner/image_waypoints). The features use pixel centres at integer coordinates (spray_core.camera: c_u =
319.5 for 640 px); Foxglove puts (0, 0) at the top-left corner of the top-left pixel, so a centre u is drawn at
u + 0.5. s* is drawn only while the plan is at most `max_age` from the features' frame (the planner publishes a
plan only while it targets a leaf; a stale one would point at a leaf that is gone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# MomentFeatures.status (spray_interfaces/msg/MomentFeatures.msg)
STATUS_OK, STATUS_NO_TARGET, STATUS_TOUCHES_BORDER = 0, 1, 2
STATUS_TEXT = {STATUS_OK: "tracking", STATUS_NO_TARGET: "no target", STATUS_TOUCHES_BORDER: "touches border"}
PIXEL_ORIGIN = 0.5  # feature pixel coordinates (centres at integers) -> Foxglove's (corner at 0)

RGBA = tuple[float, float, float, float]
S_COLOR: RGBA = (0.1, 1.0, 0.2, 1.0)  # s, tracking
S_BORDER_COLOR: RGBA = (1.0, 0.6, 0.0, 1.0)  # s, the blob touches the border (moments biased)
GOAL_COLOR: RGBA = (1.0, 0.2, 1.0, 1.0)  # s*
PATH_COLOR: RGBA = (0.2, 0.9, 1.0, 1.0)  # s_k*
TEXT_COLOR: RGBA = (1.0, 1.0, 1.0, 1.0)
TEXT_BACKGROUND: RGBA = (0.0, 0.0, 0.0, 0.6)


@dataclass(frozen=True)
class Features:
    """The fields of a spray_interfaces/MomentFeatures the view uses (px, rad)."""

    stamp_ns: int
    status: int
    xg: float
    yg: float
    size: float
    orientation: float


@dataclass(frozen=True)
class Plan:
    """/planner/image_waypoints: its stamp and the points (u, v, s3) px, s_1* first."""

    stamp_ns: int
    waypoints: tuple[tuple[float, float, float], ...]

    @property
    def goal(self) -> tuple[float, float, float] | None:
        return self.waypoints[-1] if self.waypoints else None


@dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    diameter: float
    color: RGBA
    thickness: float = 2.0


@dataclass(frozen=True)
class Polyline:
    points: tuple[tuple[float, float], ...]
    kind: str  # "strip" (connected) | "segments" (pairs)
    color: RGBA
    thickness: float = 2.0


@dataclass(frozen=True)
class Text:
    position: tuple[float, float]
    text: str
    color: RGBA = TEXT_COLOR
    background: RGBA = TEXT_BACKGROUND
    font_size: float = 14.0


@dataclass(frozen=True)
class Overlay:
    stamp_ns: int
    circles: tuple[Circle, ...] = field(default=())
    lines: tuple[Polyline, ...] = field(default=())
    texts: tuple[Text, ...] = field(default=())


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def fresh_plan(features: Features, plan: Plan | None, max_age_s: float) -> Plan | None:
    """The plan if it has a goal and its stamp lies within `max_age_s` of the features' frame, else None."""
    if plan is None or plan.goal is None:
        return None
    if abs(features.stamp_ns - plan.stamp_ns) > max_age_s * 1e9:
        return None
    return plan


def feature_error(features: Features, plan: Plan | None, max_age_s: float) -> tuple[float, float, float] | None:
    """s - s* (px) against the fresh plan's goal, or None (no target, no fresh plan, non-finite values)."""
    plan = fresh_plan(features, plan, max_age_s)
    if plan is None or features.status == STATUS_NO_TARGET:
        return None
    u, v, s3 = plan.goal
    err = (features.xg - u, features.yg - v, features.size - s3)
    return err if _finite(*err) else None


def _drawn(u: float, v: float) -> tuple[float, float]:
    return (u + PIXEL_ORIGIN, v + PIXEL_ORIGIN)


def _axis(u: float, v: float, length: float, angle: float, color: RGBA) -> Polyline:
    """The segment of `length` through (u, v) along `angle` (image axes: u right, v down)."""
    du, dv = 0.5 * length * math.cos(angle), 0.5 * length * math.sin(angle)
    return Polyline((_drawn(u - du, v - dv), _drawn(u + du, v + dv)), "segments", color)


def _cross(u: float, v: float, half: float, color: RGBA) -> Polyline:
    pts = ((u - half, v), (u + half, v), (u, v - half), (u, v + half))
    return Polyline(tuple(_drawn(*p) for p in pts), "segments", color)


def hand_overlay(features: Features, plan: Plan | None, max_age_s: float) -> Overlay:
    """The shapes of one hand frame: s, and s* with the image path while the plan is fresh."""
    status = STATUS_TEXT.get(features.status, f"status {features.status}")
    circles, lines, texts = [], [], [Text((8.0, 8.0), status)]
    seen = features.status != STATUS_NO_TARGET and _finite(
        features.xg, features.yg, features.size, features.orientation
    )
    if seen:
        color = S_COLOR if features.status == STATUS_OK else S_BORDER_COLOR
        circles.append(Circle(_drawn(features.xg, features.yg), max(features.size, 0.0), color))
        lines.append(_axis(features.xg, features.yg, features.size, features.orientation, color))
        texts.append(Text(_drawn(features.xg + 0.5 * features.size, features.yg), "s", color))
    plan = fresh_plan(features, plan, max_age_s)
    if plan is not None:
        path = tuple(_drawn(u, v) for u, v, _ in plan.waypoints if _finite(u, v))
        if len(path) >= 2:
            lines.append(Polyline(path, "strip", PATH_COLOR))
        u, v, s3 = plan.goal
        if _finite(u, v, s3):
            circles.append(Circle(_drawn(u, v), max(s3, 0.0), GOAL_COLOR))
            lines.append(_cross(u, v, 6.0, GOAL_COLOR))
            texts.append(Text(_drawn(u + 0.5 * s3, v), "s*", GOAL_COLOR))
        err = feature_error(features, plan, max_age_s) if seen else None
        if err is not None:
            texts.append(Text((8.0, 28.0), "s - s* = ({:+.1f}, {:+.1f}, {:+.1f}) px".format(*err)))
    return Overlay(features.stamp_ns, tuple(circles), tuple(lines), tuple(texts))


# 3D view -----------------------------------------------------------------------------------------------------
NOZZLE_OPEN_COLOR: RGBA = (0.1, 0.4, 1.0, 1.0)
NOZZLE_CLOSED_COLOR: RGBA = (0.6, 0.6, 0.6, 1.0)
SPOT_COLOR: RGBA = (1.0, 0.5, 0.0, 1.0)
NOZZLE_DIAMETER = 0.02  # m
SPOT_DIAMETER = 0.012  # m


@dataclass(frozen=True)
class Sphere:
    name: str  # marker namespace
    frame_id: str
    position: tuple[float, float, float]
    diameter: float
    color: RGBA


@dataclass(frozen=True)
class Segment:
    name: str
    frame_id: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    width: float
    color: RGBA


def spray_markers(nozzle, spot, nozzle_open: bool) -> list:
    """The nozzle (a sphere, blue while the planner holds it open), the spray spot and, while open, the spray's
    line from the nozzle to the spot. `nozzle`, `spot`: (frame_id, (x, y, z) m) or None; a spot in another
    frame than the nozzle gets no line (no transform here)."""
    out = []
    if nozzle is not None and _finite(*nozzle[1]):
        color = NOZZLE_OPEN_COLOR if nozzle_open else NOZZLE_CLOSED_COLOR
        out.append(Sphere("nozzle", nozzle[0], tuple(nozzle[1]), NOZZLE_DIAMETER, color))
    if spot is not None and _finite(*spot[1]):
        out.append(Sphere("spray_spot", spot[0], tuple(spot[1]), SPOT_DIAMETER, SPOT_COLOR))
        if nozzle_open and nozzle is not None and nozzle[0] == spot[0] and _finite(*nozzle[1]):
            out.append(Segment("spray", spot[0], tuple(nozzle[1]), tuple(spot[1]), 0.003, NOZZLE_OPEN_COLOR))
    return out
