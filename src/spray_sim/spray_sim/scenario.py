"""Scenario of the simulator: crop row, soil, platform, arm mount and cameras, from YAML + seed.

`load_scenario(path, seed)` reads `config/default_scenario.yaml` (documented there) or any file with the same
keys; keys that are missing take the defaults of that file (`DEFAULT_SCENARIO_PATH`). No ROS import.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from spray_core import transforms as tf
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.lens import LensModel
from spray_core.robot import RobotGeometry, scene_camera_mount

DEFAULT_SCENARIO_PATH = Path(__file__).resolve().parent.parent / "config" / "default_scenario.yaml"


def _find_default() -> Path:
    """The default scenario in the source tree, or in the installed share directory."""
    if DEFAULT_SCENARIO_PATH.is_file():
        return DEFAULT_SCENARIO_PATH
    try:  # installed (colcon): share/spray_sim/config
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("spray_sim")) / "config" / "default_scenario.yaml"
    except Exception as exc:  # noqa: BLE001 - any failure means "not found"
        raise InvalidInputError(f"default scenario not found at {DEFAULT_SCENARIO_PATH}") from exc


# Keys a scenario may give that the default file leaves out (documented there in comments).
OPTIONAL_KEYS = frozenset(
    {
        "row.row_y",
        "arm.mount_xyz",
        "arm.mount_rpy",
        "arm.initial_q",
        "cameras.scene.mount_xyz",
        "cameras.scene.mount_pitch",
        "platform.speed_profile.speed",
    }
)


def merge_scenario(base: dict, override: dict, where: str = "", strict: bool = False) -> dict:
    """`override` over `base`, recursively. `strict` (a scenario over the defaults): a key `base` does not have (and
    not in OPTIONAL_KEYS) is an error, so a mistyped key fails instead of being ignored."""
    out = copy.deepcopy(base)
    if strict and not isinstance(override or {}, dict):
        raise InvalidInputError(f"scenario section {where.rstrip('.') or '(top)'} must be a mapping, got {override!r}")
    for key, value in (override or {}).items():
        path = f"{where}{key}"
        if strict and key not in out and path not in OPTIONAL_KEYS:
            known = sorted(
                [
                    *out,
                    *(
                        k.removeprefix(where)
                        for k in OPTIONAL_KEYS
                        if k.startswith(where) and "." not in k.removeprefix(where)
                    ),
                ]
            )
            raise InvalidInputError(f"unknown scenario key {path!r} (known here: {', '.join(known)})")
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_scenario(out[key], value, path + ".", strict)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _range(cfg: dict, key: str, lo_min: float = -np.inf) -> tuple[float, float]:
    value = cfg[key]
    if not (isinstance(value, list | tuple) and len(value) == 2):
        raise InvalidInputError(f"scenario key {key!r} must be a [min, max] pair, got {value!r}")
    lo, hi = float(value[0]), float(value[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and lo_min <= lo <= hi):
        raise InvalidInputError(f"scenario key {key!r}: need {lo_min} <= min <= max, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class CameraConfig:
    camera: PinholeCamera
    rate: float
    noise_sigma: float
    exposure: float
    exposure_delay: float
    base_from_camera: np.ndarray | None = None  # fixed mount (scene camera); None: on the arm (hand camera)
    ground_interpolation: str = "nearest"  # soil texture sampling: nearest (then the PSF) or linear
    psf_sigma: float = 0.7  # px, Gaussian lens blur (3x3) when there is no motion blur; 0: off
    ground_scale: int = 1  # 2: ground at half resolution, upscaled (the upscale is the lens blur)
    lens: LensModel | None = None  # distortion of the lens (published in camera_info); None: an ideal pinhole

    @property
    def distorted(self) -> bool:
        return self.lens is not None and not self.lens.is_ideal

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.rate))


@dataclass(frozen=True)
class ScenarioArm:
    """One arm the simulated robot carries: its name (the namespace of its topics, "" for the single arm), its
    mount base_link -> arm_base_link and its initial joints."""

    name: str
    base_from_arm: np.ndarray
    initial_q: np.ndarray


@dataclass(frozen=True)
class Scenario:
    seed: int
    raw: dict  # the merged YAML dictionary (all sections)
    hand: CameraConfig
    scene: CameraConfig
    base_from_arm: np.ndarray  # base_link -> arm_base_link (the first arm's)
    initial_q: np.ndarray  # the first arm's
    arms: tuple = ()  # ScenarioArm of every arm, front first (() : one unnamed arm at base_from_arm, initial_q)

    def __post_init__(self):
        if not self.arms:
            object.__setattr__(self, "arms", (ScenarioArm("", self.base_from_arm, self.initial_q),))

    @property
    def row(self) -> dict:
        return self.raw["row"]

    @property
    def soil(self) -> dict:
        return self.raw["soil"]

    @property
    def platform(self) -> dict:
        return self.raw["platform"]

    def rng(self, stream: str) -> np.random.Generator:
        """An independent, reproducible random stream per purpose (row, jolts, noise...), from the seed."""
        key = [ord(c) for c in stream]
        return np.random.default_rng([int(self.seed), *key])


def _camera(cfg: dict, name: str) -> PinholeCamera:
    try:
        return PinholeCamera(
            int(cfg["width"]),
            int(cfg["height"]),
            float(cfg["fx"]),
            float(cfg["fy"]),
            float(cfg["cx"]),
            float(cfg["cy"]),
        )
    except KeyError as exc:
        raise InvalidInputError(f"camera {name!r} lacks intrinsic {exc}") from exc


def _camera_config(cfg: dict, name: str, base_from_camera=None) -> CameraConfig:
    rate = float(cfg["rate"])
    if not 0.1 <= rate <= 1000.0:
        raise InvalidInputError(f"camera {name!r} rate must be in [0.1, 1000] Hz, got {rate}")
    for key in ("noise_sigma", "exposure", "exposure_delay"):
        if not float(cfg[key]) >= 0.0:
            raise InvalidInputError(f"camera {name!r} {key} must be >= 0, got {cfg[key]}")
    interp = str(cfg.get("ground_interpolation", "nearest"))
    if interp not in ("nearest", "linear"):
        raise InvalidInputError(f"camera {name!r}: ground_interpolation nearest|linear, not {interp!r}")
    psf = float(cfg.get("psf_sigma", 0.7))
    if not 0.0 <= psf <= 5.0:
        raise InvalidInputError(f"camera {name!r} psf_sigma must be in [0, 5] px, got {psf}")
    scale = int(cfg.get("ground_scale", 1))
    if scale not in (1, 2):
        raise InvalidInputError(f"camera {name!r}: ground_scale must be 1 or 2, got {scale}")
    camera = _camera(cfg, name)
    coefficients = cfg.get("distortion") or []
    if not isinstance(coefficients, (list, tuple)):
        raise InvalidInputError(f"camera {name!r}: distortion must be a list of coefficients, got {coefficients!r}")
    try:
        lens = LensModel(camera, str(cfg.get("distortion_model", "plumb_bob")), tuple(float(c) for c in coefficients))
    except (InvalidInputError, TypeError, ValueError) as exc:
        raise InvalidInputError(f"camera {name!r}: {exc}") from exc
    return CameraConfig(
        camera,
        rate,
        float(cfg["noise_sigma"]),
        float(cfg["exposure"]),
        float(cfg["exposure_delay"]),
        base_from_camera,
        interp,
        psf,
        scale,
        lens,
    )


def _initial_q(arm: dict, base_from_arm: np.ndarray, row_y: float) -> np.ndarray:
    """arm.initial_q if given, else the IK of the ready pose: nozzle at base_link (ready_x, row_y,
    ready_height) with the image top looking forward (tool yaw 0 in base_link)."""
    if arm.get("initial_q") is not None:
        q0 = np.asarray(arm["initial_q"], float)
        if q0.shape != (4,) or not np.all(np.isfinite(q0)):
            raise InvalidInputError(f"arm.initial_q must be 4 finite joint values, got {arm['initial_q']!r}")
        return q0
    from spray_core.arm_model import ArmModel

    target = [float(arm["ready_x"]), row_y, float(arm["ready_height"])]
    p = tf.apply(tf.invert(base_from_arm), target)
    try:
        return ArmModel().inverse_kinematics(p, yaw=-tf.yaw_of(base_from_arm[:3, :3]))
    except ValueError as exc:
        raise InvalidInputError(
            f"the arm's ready pose (nozzle at {target} in base_link) is unreachable: {exc}"
        ) from exc


def scenario_from_dict(data: dict, seed: int = 0) -> Scenario:
    with open(_find_default()) as f:
        defaults = yaml.safe_load(f)
    raw = merge_scenario(defaults, data or {}, strict=True)
    row = raw["row"]
    for key in ("spacing", "lateral_offset", "diameter", "canopy_height", "leaf_width_ratio"):
        _range(row, key, 0.0)
    ratio_lo, ratio_hi = _range(row, "leaf_width_ratio")
    if not (ratio_lo > 0.0 and ratio_hi <= 1.0):
        raise InvalidInputError(f"leaf_width_ratio must be within (0, 1], got {row['leaf_width_ratio']!r}")
    if _range(row, "diameter")[0] <= 0.0:
        raise InvalidInputError("leaf diameters must be positive")
    if int(row["num_leaves"]) < 1:
        raise InvalidInputError(f"num_leaves must be >= 1, got {row['num_leaves']}")
    if row["lateral_mode"] not in ("alternating", "random"):
        raise InvalidInputError(f"lateral_mode must be alternating or random, got {row['lateral_mode']!r}")
    # The robot's fixed geometry comes from spray_core/robot.yaml (shared with perception and the planner), or
    # the robot file of arm.robot_geometry (several arms: robot_two_arms.yaml); a scenario may override any of it
    # by giving the keys (the mount: the single arm's only).
    arm = raw["arm"]
    robot = RobotGeometry.load(arm.get("robot_geometry") or None)
    if row.get("row_y") is None:
        row["row_y"] = robot.row_y
    base_from_arm = robot.base_from_arm
    if arm.get("mount_xyz") is not None or arm.get("mount_rpy") is not None:
        if len(robot.arms) > 1:
            raise InvalidInputError("arm.mount_xyz / mount_rpy move the single arm: give several in the robot file")
        xyz = arm.get("mount_xyz") if arm.get("mount_xyz") is not None else robot.base_from_arm[:3, 3]
        rpy = arm.get("mount_rpy") if arm.get("mount_rpy") is not None else (0.0, 0.0, 0.0)
        base_from_arm = tf.make_transform(tf.rpy_matrix(*map(float, rpy)), np.asarray(xyz, float))
    mounts = [base_from_arm] + [m.base_from_arm for m in robot.arms[1:]]
    arms = []
    for mount, T in zip(robot.arms, mounts, strict=True):
        # each arm ready at ready_x from its own mount along the row (the single arm's mount is at x = 0)
        ready = {**arm, "ready_x": float(arm["ready_x"]) + float(T[0, 3])} if len(mounts) > 1 else arm
        arms.append(ScenarioArm(mount.name, T, _initial_q(ready, T, float(row["row_y"]))))
    q0 = arms[0].initial_q
    cams = raw["cameras"]
    scene_mount = robot.base_from_scene_camera
    if cams["scene"].get("mount_xyz") is not None:
        pitch = float(cams["scene"].get("mount_pitch", 0.785))
        scene_mount = scene_camera_mount(cams["scene"]["mount_xyz"], pitch)
    return Scenario(
        seed=int(seed),
        raw=raw,
        hand=_camera_config(cams["hand"], "hand"),
        scene=_camera_config(cams["scene"], "scene", scene_mount),
        base_from_arm=base_from_arm,
        initial_q=q0,
        arms=tuple(arms),
    )


def load_scenario(path: str | Path | None = None, seed: int = 0, overrides: dict | None = None) -> Scenario:
    """Scenario from a YAML file (None or "": the default one), with optional nested overrides (tests)."""
    data: dict = {}
    if path:
        p = Path(path)
        if not p.is_file():
            raise InvalidInputError(f"scenario file not found: {p}")
        with open(p) as f:
            data = yaml.safe_load(f) or {}
        if not isinstance(data, dict):
            raise InvalidInputError(f"scenario file {p} must hold a mapping")
    return scenario_from_dict(merge_scenario(data, overrides or {}), seed)
