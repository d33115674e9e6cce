"""The whole simulated robot without ROS: world, platform, arm dynamics, cameras, events and ground truth.

`Simulation.advance()` integrates the arm up to the next scheduled event (joint state, hand frame, scene
frame, truth) and returns its time and the event names; the node publishes what they call for. Sim time is
integer nanoseconds from 0; event k of a stream at rate f is at round(k * 1e9 / f) (no drift).

Latency model (docs/DESIGN.md): a joint velocity command answering the hand frame stamped t takes effect at
t + hand frame period + `command_latency` (lockstep); `push_command(..., effective_ns=...)` lets the realtime
node apply a command on arrival instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS, ArmModel
from spray_core.config import group, setting
from spray_core.errors import InvalidInputError, NoTargetError
from spray_core.moments import MomentFeatures, features_from_moments, polygon_moments

from .arm_dynamics import ArmDynamics, ArmDynamicsConfig
from .platform import PlatformMotion
from .rendering import CameraRenderer, DistortedRenderer, make_leaf_texture, make_soil_texture
from .scenario import CameraConfig, Scenario
from .world import CropLeaf, SprayTruth, make_row, spray_truth

EVENTS = ("joint_state", "hand", "scene", "truth")


@dataclass(frozen=True)
class SimConfig:
    """The simulation core's settings (the simulator node's parameters, but for `render_hand`)."""

    physics_dt: float = setting(0.002, "arm integration step (split at command times)", unit="s", range=(1e-5, 0.01))
    joint_state_rate: float = setting(125.0, "rate of /joint_states", unit="Hz", range=(100.0, 2000.0))
    # hand-camera features come with each frame
    truth_rate: float = setting(30.0, "rate of the platform, nozzle and spray truth", unit="Hz", range=(0.1, 2000.0))
    command_latency: float = setting(
        0.010, "a command stamped t acts at t + hand frame period + this (lockstep)", unit="s", range=(0.0, 1.0)
    )
    end_margin: float = setting(0.3, "done when base_link passed the last leaf by this", unit="m", range=(0.0, 100.0))
    max_sim_time: float = setting(0.0, "sim time at which the run ends (0: no limit)", unit="s", range=(0.0, 1e6))
    # ArmDynamics.stale_commands; two hand frame periods
    stale_command_age: float = setting(
        2.0 / 30.0,
        "a command sent (realtime; arriving, lockstep) later than this "
        "after the frame it answers is counted as stale (unless it only brakes)",
        unit="s",
        range=(0.001, 10.0),
    )
    render_hand: bool = True  # build the hand camera renderer (render("hand") raises without it)
    # off: the scene camera's renderer is not even set up
    publish_scene_camera: bool = setting(True, "render (and publish) the scene camera")
    pixel_noise: bool = setting(True, "add Gaussian pixel noise (sigma from the scenario)")
    motion_blur: bool = setting(True, "blur images along the camera motion during the exposure")
    arm: ArmDynamicsConfig = group(ArmDynamicsConfig, prefix="")

    def __post_init__(self):
        if not 1e-5 <= self.physics_dt <= 0.01:
            raise InvalidInputError(f"physics_dt must be in [1e-5, 0.01] s, got {self.physics_dt}")
        for name in ("joint_state_rate", "truth_rate"):
            if not 0.1 <= getattr(self, name) <= 2000.0:
                raise InvalidInputError(f"{name} must be in [0.1, 2000] Hz")
        if not self.command_latency >= 0.0 or not self.max_sim_time >= 0.0:
            raise InvalidInputError("command_latency and max_sim_time must be >= 0")


@dataclass(frozen=True)
class LeafFeatureTruth:
    leaf_id: int
    features: MomentFeatures  # exact polygon moments of the projected leaf (pixels)
    depth: float  # m, optical-axis depth of the leaf centroid
    fully_visible: bool  # every outline vertex inside the image


def _camera_renderer(cfg: CameraConfig, soil, soil_res: float, leaves, textures, rng):
    """The renderer of one camera: an ideal pinhole, or the ideal image seen through the lens's distortion."""

    def make(camera, noise_sigma=0.0):
        return CameraRenderer(
            camera,
            soil,
            soil_res,
            leaves,
            textures,
            noise_sigma,
            rng,
            cfg.ground_interpolation,
            cfg.psf_sigma,
            cfg.ground_scale,
        )

    if cfg.distorted:
        return DistortedRenderer(cfg.lens, make, cfg.noise_sigma, rng)
    return make(cfg.camera, cfg.noise_sigma)


@dataclass
class SimArm:
    """One arm of the simulated robot: its name ("" for the single arm), mount, dynamics, hand camera and nozzle."""

    name: str
    base_from_arm: np.ndarray  # base_link -> arm_base_link
    dynamics: ArmDynamics
    hand_renderer: object | None
    nozzle_open: bool = False


class Simulation:
    """The simulated robot. Several arms (the scenario's robot file): every per-arm call takes `arm`, the arm's
    index (0, the first, by default); `arm` (the attribute) and `nozzle_open` are the first arm's."""

    def __init__(self, scenario: Scenario, config: SimConfig | None = None, arm_model: ArmModel | None = None):
        self.scenario = scenario
        self.config = config or SimConfig()
        self.model = arm_model or ArmModel()
        self.leaves: list[CropLeaf] = make_row(scenario)
        self.last_leaf_x = float(max(lf.leaf.position[0] for lf in self.leaves))
        self.platform = PlatformMotion.from_scenario(scenario, self.last_leaf_x + 5.0)
        self.t_ns = 0
        self._next = dict.fromkeys(EVENTS, 0)
        self._count = dict.fromkeys(EVENTS, 0)
        self._rates = {
            "joint_state": self.config.joint_state_rate,
            "hand": scenario.hand.rate,
            "scene": scenario.scene.rate,
            "truth": self.config.truth_rate,
        }
        self.hand_period_ns = scenario.hand.period_ns
        self.render_ms = {"hand": [], "scene": []}

        soil_cfg = scenario.soil
        soil = make_soil_texture(soil_cfg, scenario.rng("soil"))
        res = float(soil_cfg["resolution"])
        leaf_rng = scenario.rng("leaf_textures")
        tex_res = float(scenario.row["texture_resolution"])
        textures = [make_leaf_texture(lf, tex_res, leaf_rng) for lf in self.leaves]
        hand, scene = scenario.hand, scenario.scene
        self.scene_renderer = None
        self.arms: list[SimArm] = []
        for k, a in enumerate(scenario.arms):
            suffix = f"_{a.name}" if k else ""  # the first arm's streams as a one-arm robot's: same runs
            dynamics = ArmDynamics(a.initial_q, self.config.arm, scenario.rng("encoders" + suffix))
            dynamics.stale_after_ns = int(round(self.config.stale_command_age * 1e9))
            renderer = None
            if self.config.render_hand:
                noise = scenario.rng("hand_noise" + suffix)
                renderer = _camera_renderer(hand, soil, res, self.leaves, textures, noise)
            self.arms.append(SimArm(a.name, a.base_from_arm, dynamics, renderer))
        if self.config.publish_scene_camera:
            # The scene camera sees the ground from further away: a 2x coarser tile avoids aliasing.
            half = (soil.shape[1] // 2, soil.shape[0] // 2)
            soil_half = cv2.resize(soil, half, interpolation=cv2.INTER_AREA)
            self.scene_renderer = _camera_renderer(
                scene, soil_half, 2 * res, self.leaves, textures, scenario.rng("scene_noise")
            )

    # ---------------------------------------------------------------------------------------------- arms
    @property
    def arm(self) -> ArmDynamics:
        """The first arm's dynamics."""
        return self.arms[0].dynamics

    @property
    def rear_offset(self) -> float:
        """m, how far the rearmost arm's mount lies behind the first arm's (0 with one arm)."""
        xs = [float(a.base_from_arm[0, 3]) for a in self.arms]
        return xs[0] - min(xs)

    @property
    def hand_renderer(self):
        return self.arms[0].hand_renderer

    @property
    def nozzle_open(self) -> bool:
        return self.arms[0].nozzle_open

    @nozzle_open.setter
    def nozzle_open(self, value: bool) -> None:
        self.arms[0].nozzle_open = bool(value)

    # --------------------------------------------------------------------------------------------- poses
    @property
    def t(self) -> float:
        return self.t_ns * 1e-9

    def world_from_base(self, t: float | None = None) -> np.ndarray:
        return self.platform.pose(self.t if t is None else t)

    def world_from_arm_base(self, t: float | None = None, arm: int = 0) -> np.ndarray:
        return self.world_from_base(t) @ self.arms[arm].base_from_arm

    def _tool_pose(self, frame_pose, t: float | None = None, q=None, arm: int = 0) -> np.ndarray:
        R, p = frame_pose(self.arms[arm].dynamics.q if q is None else q)
        return self.world_from_arm_base(t, arm) @ tf.make_transform(R, p)

    def hand_camera_pose(self, t: float | None = None, q=None, arm: int = 0) -> np.ndarray:
        """odom -> hand_camera_optical (with the platform's jolt)."""
        return self._tool_pose(self.model.camera_pose, t, q, arm)

    def nozzle_pose(self, t: float | None = None, q=None, arm: int = 0) -> np.ndarray:
        return self._tool_pose(self.model.nozzle_pose, t, q, arm)

    def scene_camera_pose(self, t: float | None = None) -> np.ndarray:
        return self.world_from_base(t) @ self.scenario.scene.base_from_camera

    # ---------------------------------------------------------------------------------------------- time
    def next_event_ns(self) -> int:
        return min(self._next.values())

    def next_time(self, stream: str) -> int:
        """The next time (ns) of one event stream ("hand", "scene", "joint_state", "truth")."""
        return self._next[stream]

    def next_times(self) -> dict[str, int]:
        """The next time (ns) of each event stream."""
        return dict(self._next)

    def advance(self) -> tuple[int, list[str]]:
        """Integrate to the next event; return (t_ns, events due at t_ns) and schedule their next ones."""
        t_next = self.next_event_ns()
        for a in self.arms:
            a.dynamics.advance_to(t_next, int(round(self.config.physics_dt * 1e9)))
        self.t_ns = t_next
        due = [e for e in EVENTS if self._next[e] == t_next]
        for e in due:
            self._count[e] += 1
            self._next[e] = int(round(self._count[e] * 1e9 / self._rates[e]))
        return t_next, due

    def push_command(
        self, stamp_ns: int, velocity, effective_ns: int | None = None, sent_ns: int | None = None, arm: int = 0
    ) -> int:
        """Queue a joint velocity command (4 values, ACTIVE_JOINTS order) answering the frame stamped stamp_ns;
        returns its effective time (ns): the lockstep latency model's, or `effective_ns` (realtime: arrival).
        `sent_ns`: when the controller sent it (realtime), by which its age is judged (ArmDynamics)."""
        if effective_ns is None:
            effective_ns = self.command_effective_ns(stamp_ns)
            # lockstep: sent, at the latest, at the sim time it arrived (the physics waited for it). Judged at its
            # effect instead, every command of an actuator slower than the stale age minus a frame was stale and
            # refused: the "latency +50 ms" condition held the arm still
            sent_ns = self.t_ns if sent_ns is None else sent_ns
        self.arms[arm].dynamics.push_command(effective_ns, velocity, int(stamp_ns), sent_ns)
        return effective_ns

    def command_effective_ns(self, stamp_ns: int) -> int:
        """The latency model: when a command answering the frame stamped stamp_ns acts (lockstep; the nozzle's
        commands too)."""
        return int(stamp_ns) + self.hand_period_ns + int(round(self.config.command_latency * 1e9))

    def finished(self) -> str | None:
        """Why the run is over, or None."""
        if self.config.max_sim_time > 0 and self.t >= self.config.max_sim_time:
            return f"max_sim_time {self.config.max_sim_time:.3f} s reached"
        x = self.platform.profile.distance(self.t)
        # the rearmost arm's mount has passed it: a rear arm's stretch lies behind base_link by its mount's x
        end = self.last_leaf_x + self.config.end_margin + self.rear_offset
        if x > end:
            return f"platform passed the last leaf (x = {x:.3f} m > {end:.3f}: the leaf + margin + rear arm)"
        return None

    # ---------------------------------------------------------------------------------------------- sensors
    def joint_state(self, arm: int = 0) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
        q, qd = self.arms[arm].dynamics.measured()
        return ACTIVE_JOINTS, q, qd

    def _camera_poses(
        self, which: str, t: float | None = None, state=None, arm: int = 0
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(pose at the end of the exposure, at its start or None); `state`: the arm's (q, qd) to use."""
        cfg = self.scenario.hand if which == "hand" else self.scenario.scene
        t_end = (self.t if t is None else t) - cfg.exposure_delay
        dyn = self.arms[arm].dynamics
        q, qd = (dyn.q, dyn.qd) if state is None else state
        q_end = q - qd * cfg.exposure_delay

        def hand(t, q):
            return self.hand_camera_pose(t, q, arm)

        pose = hand if which == "hand" else (lambda t, q=None: self.scene_camera_pose(t))
        end = pose(t_end, q_end) if which == "hand" else pose(t_end)
        start = None
        if self.config.motion_blur and cfg.exposure > 0:
            t0 = t_end - cfg.exposure
            start = pose(t0, q_end - qd * cfg.exposure) if which == "hand" else pose(t0)
        return end, start

    def render(self, which: str, t: float | None = None, arm: int = 0) -> np.ndarray:
        """The current image of camera `which` ("hand" or "scene"), RGB uint8. The scene camera sees no arm, only
        the platform's motion, which is a function of time: `t` (s) renders its image of that instant later (the
        realtime simulator renders it beside its loop); the hand camera's is the current one (see
        `render_hand_ahead` for the one to come)."""
        t0 = time.perf_counter()
        renderer = self.arms[arm].hand_renderer if which == "hand" else self.scene_renderer
        if renderer is None:
            flag = "render_hand" if which == "hand" else "publish_scene_camera"
            raise InvalidInputError(f"the {which} camera is disabled (SimConfig.{flag})")
        if t is not None and which != "scene":
            raise InvalidInputError("only the scene camera's image can be rendered for another instant")
        return self._render(which, renderer, *self._camera_poses(which, t, arm=arm), t0)

    def render_hand_ahead(self, t_ns: int, arm: int = 0) -> np.ndarray:
        """The hand camera's image at the coming instant t_ns (>= now), rendered now: the arm integrated to t_ns on a
        copy, with the commands queued so far. A command arriving in the few ms until t_ns is not in the image:
        its effect on the pose by then (through the motor's 30 ms lag) is far under a pixel, as a real exposure
        integrates the last few ms too. The realtime simulator renders a frame this way just before it is due,
        so it leaves at its stamp instead of a render later."""
        t0 = time.perf_counter()
        a = self.arms[arm]
        if a.hand_renderer is None:
            raise InvalidInputError("the hand camera is disabled (SimConfig.render_hand)")
        if t_ns < self.t_ns:
            raise InvalidInputError(f"render_hand_ahead: {t_ns} ns lies in the past (now {self.t_ns} ns)")
        state = a.dynamics.predicted(int(t_ns), int(round(self.config.physics_dt * 1e9)))
        return self._render("hand", a.hand_renderer, *self._camera_poses("hand", t_ns * 1e-9, state, arm), t0)

    def _render(self, which: str, renderer, end, start, t0: float) -> np.ndarray:
        img = renderer.render(end, start, noise=self.config.pixel_noise)
        ms = self.render_ms[which]
        ms.append((time.perf_counter() - t0) * 1e3)
        if len(ms) > 300:
            del ms[:100]
        return img

    # ------------------------------------------------------------------------------------------------ truth
    def spray(self, arm: int = 0) -> SprayTruth:
        return spray_truth(self.leaves, self.nozzle_pose(arm=arm))

    def hand_features_truth(self, arm: int = 0) -> list[LeafFeatureTruth]:
        """Exact features of each leaf touching the hand image (what a perfect segmentation would give)."""
        cam = self.scenario.hand.camera
        world_from_cam, _ = self._camera_poses("hand", arm=arm)
        out = []
        renderer = self.arms[arm].hand_renderer or CameraRenderer(  # geometry only: no textures needed
            cam, np.zeros((64, 64, 3), np.uint8), 1.0, self.leaves, [None] * len(self.leaves)
        )
        for i, poly, depth in renderer.visible_leaves(world_from_cam):
            inside = cam.contains(poly)
            if not np.any(inside):
                continue
            try:
                feats = features_from_moments(polygon_moments(poly))
            except NoTargetError:
                continue
            out.append(LeafFeatureTruth(self.leaves[i].leaf_id, feats, depth, bool(np.all(inside))))
        return out

    def platform_twist(self) -> tuple[np.ndarray, np.ndarray]:
        return self.platform.velocity_in_base(self.t)

    def render_cost_ms(self, which: str) -> float:
        ms = self.render_ms[which]
        return float(np.median(ms)) if ms else float("nan")
