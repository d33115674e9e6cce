"""A URDF's kinematic tree and the transforms of its joints (no rclpy): what robot_state_publisher computes.

`KinematicTree.from_urdf(text)` reads the links and joints (fixed, revolute, continuous, prismatic; the others are
refused, the arm has none); `fixed_transforms()` are the joints that never move (/tf_static) and
`moving_transforms(positions)` those of the movable joints at the given positions (/tf), each as (parent link,
child link, 4x4 parent <- child). Malformed URDFs raise InvalidInputError with what is wrong.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from spray_core import transforms as tf
from spray_core.errors import InvalidInputError

FIXED = "fixed"
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # 4x4, parent link <- joint frame at zero position
    axis: np.ndarray  # unit vector in the joint frame

    def __post_init__(self):
        # Rodrigues' rotation about the axis, R(a) = I + sin(a) K + (1 - cos(a)) K^2, in the parent's axes:
        # origin R(a) = origin + sin(a) origin K + (1 - cos(a)) origin K^2 (3 array operations a joint state)
        x, y, z = self.axis
        k = np.zeros((4, 4))
        k[:3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
        object.__setattr__(self, "_origin_k", self.origin @ k)
        object.__setattr__(self, "_origin_k2", self.origin @ k @ k)

    def transform(self, position: float = 0.0) -> np.ndarray:
        """parent <- child at `position` (rad for revolute/continuous, m for prismatic)."""
        if self.type == FIXED:
            return self.origin
        if self.type == "prismatic":
            motion = np.eye(4)
            motion[:3, 3] = self.axis * position
            return self.origin @ motion
        return self.origin + math.sin(position) * self._origin_k + (1.0 - math.cos(position)) * self._origin_k2


def _floats(text: str | None, n: int, what: str, default: tuple) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [float(v) for v in text.split()]
    except ValueError as exc:
        raise InvalidInputError(f"{what}: not {n} numbers: {text!r}") from exc
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise InvalidInputError(f"{what}: need {n} finite numbers, got {text!r}")
    return np.array(values)


def _parse_joint(el: ET.Element) -> Joint:
    name = el.get("name")
    kind = el.get("type")
    if not name:
        raise InvalidInputError("URDF: a joint without a name")
    if kind != FIXED and kind not in MOVABLE_TYPES:
        raise InvalidInputError(
            f"URDF joint {name!r}: type {kind!r} not supported ({FIXED}, {', '.join(MOVABLE_TYPES)})"
        )
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise InvalidInputError(f"URDF joint {name!r}: needs <parent link=...> and <child link=...>")
    origin = el.find("origin")
    xyz = _floats(None if origin is None else origin.get("xyz"), 3, f"joint {name!r} origin xyz", (0, 0, 0))
    rpy = _floats(None if origin is None else origin.get("rpy"), 3, f"joint {name!r} origin rpy", (0, 0, 0))
    axis_el = el.find("axis")
    axis = _floats(None if axis_el is None else axis_el.get("xyz"), 3, f"joint {name!r} axis", (1, 0, 0))
    norm = float(np.linalg.norm(axis))
    if kind != FIXED and norm < 1e-9:
        raise InvalidInputError(f"URDF joint {name!r}: zero axis")
    return Joint(
        name,
        kind,
        parent.get("link"),
        child.get("link"),
        tf.make_transform(tf.rpy_matrix(*rpy), xyz),
        axis / norm if norm > 0 else axis,
    )


class KinematicTree:
    """Links and joints of a URDF, one tree with a single root."""

    def __init__(self, robot_name: str, links: list[str], joints: list[Joint]):
        self.robot_name = robot_name
        self.links = tuple(links)
        self.joints = tuple(joints)
        known = set(links)
        parent_of: dict[str, str] = {}
        for j in joints:
            for link in (j.parent, j.child):
                if link not in known:
                    raise InvalidInputError(f"URDF joint {j.name!r} names the unknown link {link!r}")
            if j.child in parent_of:
                raise InvalidInputError(f"URDF link {j.child!r} has two parent joints")
            parent_of[j.child] = j.parent
        if len({j.name for j in joints}) != len(joints):
            raise InvalidInputError("URDF: two joints with the same name")
        roots = [link for link in links if link not in parent_of]
        if len(roots) != 1:
            raise InvalidInputError(f"URDF must form one tree with one root link, found roots {roots}")
        self.root = roots[0]
        for link in links:  # every link must lead to the root, without a cycle
            seen, at = set(), link
            while at != self.root:
                if at in seen:
                    raise InvalidInputError(f"URDF: the joints form a cycle through {at!r}")
                seen.add(at)
                at = parent_of[at]
        self._parent_joint = {j.child: j for j in joints}
        self.movable_joints = tuple(j.name for j in joints if j.type != FIXED)

    @classmethod
    def from_urdf(cls, text: str) -> KinematicTree:
        try:
            robot = ET.fromstring(text)
        except ET.ParseError as exc:
            raise InvalidInputError(f"URDF is not well-formed XML: {exc}") from exc
        if robot.tag != "robot":
            raise InvalidInputError(f"URDF root element must be <robot>, got <{robot.tag}>")
        links = [el.get("name") for el in robot.findall("link")]
        if not links or not all(links) or len(set(links)) != len(links):
            raise InvalidInputError("URDF needs links with distinct names")
        return cls(robot.get("name", ""), links, [_parse_joint(el) for el in robot.findall("joint")])

    def fixed_transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, parent <- child) of every fixed joint."""
        return [(j.parent, j.child, j.origin) for j in self.joints if j.type == FIXED]

    def moving_transforms(self, positions: dict[str, float]) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, parent <- child) of each movable joint named in `positions` (others are left out, as
        robot_state_publisher does: a joint's transform goes out when its position is known)."""
        return [(j.parent, j.child, j.transform(positions[j.name])) for j in self.joints if j.name in positions]
