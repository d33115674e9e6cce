"""The robot's fixed geometry (arm mount, scene camera mount, nominal row lane) from `robot.yaml`."""

from dataclasses import dataclass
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


@dataclass(frozen=True)
class RobotGeometry:
    base_from_arm: np.ndarray  # 4x4, base_link <- arm_base_link
    base_from_scene_camera: np.ndarray  # 4x4, base_link <- scene_camera_optical
    row_y: float

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RobotGeometry":
        p = Path(path) if path else ROBOT_YAML
        data = load_yaml_file(p, "robot geometry file", InvalidInputError)
        try:
            mount, cam = data["arm_mount"], data["scene_camera"]
            values = [*mount["xyz"], *mount["rpy"], *cam["xyz"], cam["pitch"], data["row_y"]]
        except (KeyError, TypeError) as exc:
            raise InvalidInputError(f"robot geometry file {p} is unreadable or incomplete: {exc}") from exc
        require_finite(f"robot geometry in {p}", values)
        return cls(
            tf.make_transform(tf.rpy_matrix(*map(float, mount["rpy"])), np.asarray(mount["xyz"], float)),
            scene_camera_mount(cam["xyz"], cam["pitch"]),
            float(data["row_y"]),
        )
