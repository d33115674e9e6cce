"""The robot's URDF as published on /robot_description (no rclpy): the arm's URDF (spray_core/urdf/spray_arm.urdf,
rooted at arm_base_link, the model spray_core.arm_model loads into Pinocchio) under `base_link`, with the mounts
of spray_core/robot.yaml (`RobotGeometry`: the arm mount and the scene camera) as fixed joints.

Why composed here and not written into spray_arm.urdf: the arm model's Pinocchio model must stay rooted at
arm_base_link (its poses and Jacobians are in that frame), and robot.yaml is the one place every node reads the
mounts from (the planner and the scene localizer take another with `robot_geometry`), so the description follows
the same file instead of repeating its numbers.

Frames added: base_link -> arm_base_link (joint `arm_mount_joint`), base_link -> scene_camera_link (REP-103 camera
body, x along the optical axis; `scene_camera_joint`) -> scene_camera_optical (`scene_camera_optical_joint`, the
standard body -> optical rotation, as the arm's hand camera).

Several arms (a robot file with `arms`): the arm's URDF once per arm, every link and joint of it named with the
arm's prefix (`arm_rear/arm_base_link`, `arm_rear/waist`: robot_state_publisher's frame_prefix, and unique joint
names in the one description), each mounted on base_link by `<prefix>arm_mount_joint`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS, PASSIVE_JOINT, URDF_PATH
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import topics

ROBOT_NAME = "spray_robot"
_SHOULDER, _ELBOW = ACTIVE_JOINTS[1], ACTIVE_JOINTS[2]


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    def text(values, digits: int) -> str:
        return " ".join(f"{v + 0.0:.{digits}g}" if abs(v) > 1e-15 else "0" for v in values)

    ET.SubElement(parent, "origin", xyz=text(T[:3, 3], 12), rpy=text(tf.rpy_of(T[:3, :3]), 15))


def _fixed_joint(robot: ET.Element, name: str, parent: str, child: str, T: np.ndarray) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    _origin(joint, T)


def compose_urdf(arm_urdf: str, geometry: RobotGeometry) -> str:
    """The robot's URDF: `arm_urdf` (root arm_base_link) mounted on base_link, plus the scene camera."""
    try:
        # the arm's comments document its numbers: kept for whoever reads /robot_description
        arm = ET.fromstring(arm_urdf, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    except ET.ParseError as exc:
        raise InvalidInputError(f"arm URDF is not well-formed XML: {exc}") from exc
    links = {el.get("name") for el in arm.findall("link")}
    taken = {topics.BASE_LINK, topics.SCENE_CAMERA_LINK, topics.SCENE_CAMERA_OPTICAL} & links
    if topics.ARM_BASE_LINK not in links or taken:
        raise InvalidInputError(
            f"the arm URDF must have the link {topics.ARM_BASE_LINK!r} and none of {sorted(taken)} (added here)"
        )
    robot = ET.Element("robot", name=ROBOT_NAME)
    robot.append(ET.Comment(" Composed by spray_description.robot_description from the arm's URDF and robot.yaml "))
    ET.SubElement(robot, "link", name=topics.BASE_LINK)
    for mount in geometry.arms:
        prefix = mount.frame_prefix
        arm_base = topics.arm_frame(prefix, topics.ARM_BASE_LINK)
        _fixed_joint(robot, f"{prefix}arm_mount_joint", topics.BASE_LINK, arm_base, mount.base_from_arm)
        for el in arm:
            robot.append(_prefixed(el, prefix) if prefix else el)
    # The scene camera's body frame looks along the optical axis; the optical frame is the standard rotation of it.
    base_from_optical = geometry.base_from_scene_camera
    body_from_optical = tf.make_transform(tf.OPTICAL_FROM_BODY.T)
    base_from_body = base_from_optical @ tf.invert(body_from_optical)
    ET.SubElement(robot, "link", name=topics.SCENE_CAMERA_LINK)
    ET.SubElement(robot, "link", name=topics.SCENE_CAMERA_OPTICAL)
    _fixed_joint(robot, "scene_camera_joint", topics.BASE_LINK, topics.SCENE_CAMERA_LINK, base_from_body)
    _fixed_joint(
        robot, "scene_camera_optical_joint", topics.SCENE_CAMERA_LINK, topics.SCENE_CAMERA_OPTICAL, body_from_optical
    )
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _prefixed(element: ET.Element, prefix: str) -> ET.Element:
    """A copy of an arm URDF element (link, joint, comment) with its link and joint names prefixed."""
    import copy

    el = copy.deepcopy(element)
    if el.tag in ("link", "joint"):
        el.set("name", prefix + el.get("name"))
    for ref in el.iter():
        if ref.tag in ("parent", "child") and ref.get("link"):
            ref.set("link", prefix + ref.get("link"))
        elif ref.tag == "mimic" and ref.get("joint"):
            ref.set("joint", prefix + ref.get("joint"))
    return el


def load_robot_urdf(urdf_file: str = "", robot_geometry: str = "") -> str:
    """compose_urdf of the arm URDF file ('' = spray_core's) and the robot geometry file ('' = spray_core's)."""
    path = Path(urdf_file) if urdf_file else URDF_PATH
    if not path.is_file():
        raise InvalidInputError(f"URDF not found: {path}")
    return compose_urdf(path.read_text(), RobotGeometry.load(robot_geometry or None))


def joint_positions(names, positions, known) -> dict[str, float]:
    """{joint: position} of a JointState's names and positions, the joints of `known` only (others ignored, as
    robot_state_publisher does), with the arm's passive wrist pitch = -(shoulder + elbow) when the message leaves
    it out (the parallelogram: URDF's <mimic> cannot express a sum, see spray_arm.urdf). Raises InvalidInputError
    when the lengths disagree, a name repeats or a position is not finite."""
    names, positions = list(names), list(positions)
    if len(names) != len(positions):
        raise InvalidInputError(f"joint state has {len(names)} names but {len(positions)} positions")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"joint state names a joint twice: {names}")
    out = {}
    for name, value in zip(names, positions, strict=True):
        if name in known:
            if not np.isfinite(value):
                raise InvalidInputError(f"joint {name!r} has the non-finite position {value!r}")
            out[name] = float(value)
    if PASSIVE_JOINT in known and PASSIVE_JOINT not in out and _SHOULDER in out and _ELBOW in out:
        out[PASSIVE_JOINT] = -(out[_SHOULDER] + out[_ELBOW])
    return out
