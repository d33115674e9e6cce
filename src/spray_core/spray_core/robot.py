"""The robot's fixed geometry (arm mount, scene camera mount, nominal row lane) from `robot.yaml`."""

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import transforms as tf
from .config import load_yaml_file
from .errors import InvalidInputError, require_finite

ROBOT_YAML = Path(__file__).resolve().parent / "robot.yaml"


def scene_camera_mount(xyz, pitch: float) -> np.ndarray:
    """base_link -> scene_camera_optical: a camera at `xyz` looking along +x, `pitch` rad below the horizon."""
    body = tf.rot_y(float(pitch))  # REP-103 camera body: x along the optical axis; +pitch about y looks down
    return tf.make_transform(body @ tf.OPTICAL_FROM_BODY.T, np.asarray(xyz, float))


def robot_file(path: str | Path | None) -> Path:
    """The robot file `path` names: None or '' spray_core's robot.yaml; a bare file name that is no file here, one
    shipped beside it (`robot_two_arms.yaml`); else the path itself."""
    if not path:
        return ROBOT_YAML
    p = Path(path)
    if not p.exists() and p.name == str(path) and (ROBOT_YAML.parent / p).is_file():
        return ROBOT_YAML.parent / p
    return p


def min_arm_separation() -> float:
    """m, waist axis to waist axis: arms closer than this could touch (each stays within ARM_HORIZONTAL_EXTENT of
    its waist axis), farther apart their regions are disjoint whatever their joints do."""
    from .arm_model import ARM_HORIZONTAL_EXTENT

    return 2.0 * ARM_HORIZONTAL_EXTENT


@dataclass(frozen=True)
class ArmMount:
    """One arm on the platform: its name (the namespace of its chain and the prefix of its frames; "" for the
    single arm of `arm_mount`, which keeps the root namespace) and base_link <- arm_base_link."""

    name: str
    base_from_arm: np.ndarray  # 4x4

    @property
    def namespace(self) -> str:
        return f"/{self.name}" if self.name else ""

    @property
    def frame_prefix(self) -> str:
        return f"{self.name}/" if self.name else ""


def _mount(entry, what: str, p) -> np.ndarray:
    try:
        values = [*entry["xyz"], *entry["rpy"]]
    except (KeyError, TypeError) as exc:
        raise InvalidInputError(f"robot geometry file {p}: {what} needs xyz and rpy: {exc}") from exc
    require_finite(f"{what} in {p}", values)
    if len(values) != 6:
        raise InvalidInputError(f"robot geometry file {p}: {what} needs 3 xyz and 3 rpy values")
    return tf.make_transform(tf.rpy_matrix(*map(float, entry["rpy"])), np.asarray(entry["xyz"], float))


@dataclass(frozen=True)
class RobotGeometry:
    base_from_arm: np.ndarray  # 4x4, base_link <- arm_base_link of the first arm (the only one by default)
    base_from_scene_camera: np.ndarray  # 4x4, base_link <- scene_camera_optical
    row_y: float
    arms: tuple[ArmMount, ...] = ()  # every arm, front first; () means one unnamed arm at base_from_arm

    def __post_init__(self):
        if not self.arms:
            object.__setattr__(self, "arms", (ArmMount("", self.base_from_arm),))

    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.arms)

    def arm(self, name: str) -> ArmMount:
        """The arm called `name` ("" or None: the first)."""
        if not name:
            return self.arms[0]
        for a in self.arms:
            if a.name == name:
                return a
        raise InvalidInputError(f"no arm {name!r} on this robot (its arms: {list(self.arm_names)})")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RobotGeometry":
        """From a robot file: one arm (`arm_mount`) or several (`arms`: a list of {name, xyz, rpy}, front first;
        names are ROS namespace tokens, the arms at least `min_arm_separation()` apart so no two can reach the
        same point)."""
        p = robot_file(path)
        data = load_yaml_file(p, "robot geometry file", InvalidInputError)
        try:
            cam = data["scene_camera"]
            values = [*cam["xyz"], cam["pitch"], data["row_y"]]
        except (KeyError, TypeError) as exc:
            raise InvalidInputError(f"robot geometry file {p} is unreadable or incomplete: {exc}") from exc
        require_finite(f"robot geometry in {p}", values)
        if ("arm_mount" in data) == ("arms" in data):
            raise InvalidInputError(f"robot geometry file {p} needs exactly one of arm_mount (one arm) or arms")
        if "arm_mount" in data:
            arms = (ArmMount("", _mount(data["arm_mount"], "arm_mount", p)),)
        else:
            entries = data["arms"]
            if not isinstance(entries, list) or not entries:
                raise InvalidInputError(f"robot geometry file {p}: arms must be a non-empty list")
            arms = []
            for k, entry in enumerate(entries):
                name = entry.get("name") if isinstance(entry, dict) else None
                if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
                    raise InvalidInputError(
                        f"robot geometry file {p}: arm {k} needs a name made of letters, digits and _ "
                        f"(its namespace), got {name!r}"
                    )
                arms.append(ArmMount(name, _mount(entry, f"arm {name}", p)))
            names = [a.name for a in arms]
            if len(set(names)) != len(names):
                raise InvalidInputError(f"robot geometry file {p}: arm names repeat: {names}")
            limit = min_arm_separation()
            for i, a in enumerate(arms):
                for b in arms[i + 1 :]:
                    d = float(np.linalg.norm(a.base_from_arm[:2, 3] - b.base_from_arm[:2, 3]))
                    if d < limit:
                        raise InvalidInputError(
                            f"robot geometry file {p}: arms {a.name} and {b.name} are {d:.3f} m apart, closer "
                            f"than {limit:.3f} m: their regions would overlap"
                        )
            arms = tuple(arms)
        return cls(arms[0].base_from_arm, scene_camera_mount(cam["xyz"], cam["pitch"]), float(data["row_y"]), arms)

    def for_arm(self, name: str) -> "RobotGeometry":
        """This robot as one arm sees it: base_from_arm that arm's mount."""
        return replace(self, base_from_arm=self.arm(name).base_from_arm)
