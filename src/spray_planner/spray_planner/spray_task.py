"""The spray task as an explicit state machine (no ROS): which crop, pre-position, target, spray, release.

    IDLE ──crop ahead──▶ PREPOSITION ──leaf in view──▶ TARGET ──converged──▶ SPRAY ──0.5 s──▶ RELEASE ─▶ next
                          ▲      │                        │  │                 │
                          └lost──┘◀────────lost───────────┘  └timeout/left──▶ ABORT ◀──lost/left──┘

A crop is started only with `min_window_time` left in its reachable window, and one still not in view with less
than `acquire_deadline` left is skipped ("skipped: cannot be finished in the window"), so that at high platform
speeds the arm goes for the next crop in time instead of chasing one it cannot finish and missing both.

Every step returns a `Decision`: the camera twist to command, whether the nozzle is open, the state and the
reason for it, so a run can be audited. The nozzle is open only in SPRAY, and only while the features of the
tracked leaf are fresh and valid; anything else closes it.

Crops come from the scene camera (positions in base_link, diameters). Once a crop has passed under the robot the
scene camera no longer sees it, so the task keeps its own memory and predicts each crop's position from the last
sighting and the platform velocity (crops are fixed on the ground: they move at −v_platform in base_link).
"""

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from spray_core.arm_model import NOZZLE_IN_CAMERA
from spray_core.camera import PinholeCamera
from spray_core.config import setting
from spray_core.errors import InvalidInputError
from spray_core.features import STATUS_NO_TARGET, STATUS_OK, STATUS_TOUCHES_BORDER

from .arm_bridge import ArmOnRobot
from .potential_field import PotentialFieldParams, feature_error
from .servo import METHODS, VisualServo

IDLE, PREPOSITION, TARGET, SPRAY, RELEASE, ABORT = "IDLE", "PREPOSITION", "TARGET", "SPRAY", "RELEASE", "ABORT"
HEIGHT_FACTOR = 2.8  # the paper's nozzle height above the leaf: h − h1 = 2.8 d
SPRAY_TOLERANCE = 0.1  # the spot within 0.1 d of the centroid: an effective spray (DESIGN.md, Table 1)
HEIGHT_TOLERANCE = 0.05  # the nozzle height within 5 % of h


@dataclass
class TaskConfig:
    """The spray task's settings (the planner's parameters) and its finer tuning (plain fields, not parameters)."""

    method: str = setting("potential_field", "potential_field (the paper's method) or baseline (ref. [6])",
                          choices=METHODS)
    # 12 converged in time a little more often at 0.275 m/s, but sprayed 10 % fewer leaves effectively at
    # 0.125 m/s: 24 vs 27 of 30 over seeds 11-13; 16 oscillates
    servo_gain: float = setting(8.0, "IBVS gain λ", unit="1/s", range=(0.1, 30.0))
    spray_duration: float = setting(0.5, "nozzle open time per crop", unit="s", range=(0.05, 5.0))
    target_timeout: float = setting(2.5, "time allowed to converge, from entering TARGET", unit="s",
                                    range=(0.1, 30.0))
    lost_timeout: float = setting(0.25, "time without valid features before the target is lost", unit="s",
                                  range=(0.0, 5.0))
    feature_max_age: float = 0.1  # s: older features never keep the nozzle open
    # ≈ 0.06 d at the spray height: 0.1 d = 20 px
    converge_px: float = setting(12.0, "centroid error to start spraying", unit="px", range=(0.1, 100.0))
    converge_px_hurried: float = setting(16.0, "centroid error to start spraying once the crop has less than "
                                         "hurry_time + the spray left in its window (0: converge_px always)",
                                         unit="px", range=(0.0, 100.0))
    hurry_time: float = setting(0.5, "see converge_px_hurried", unit="s", range=(0.0, 10.0))
    # half the 5 % height tolerance
    converge_size: float = setting(0.025, "relative size error to start spraying", range=(0.001, 0.5))
    # the rate test below needs two frames anyway
    converge_frames: int = setting(1, "consecutive frames within the tolerances to spray", range=(1, 30))
    # an error swinging through zero is no convergence
    converge_rate_px: float = setting(4.0, "... with the centroid moving less than this per frame (0: not "
                                      "checked)", unit="px", range=(0.0, 100.0))
    shape_frames: int = 8  # valid frames averaged for the leaf's shape ratio s3/d_px (then s* is held)
    # The eye-in-hand diameter is d_px·(z_camera − z_leaf)/fx, averaged over the same frames
    hand_diameter_weight: float = setting(0.7, "weight of the eye-in-hand camera's leaf diameter against the scene "
                                          "camera's in the d that sets s* (0: the scene camera's alone)",
                                          range=(0.0, 1.0))
    settle_frames: int = 8  # ... or spray once the error has stopped changing for this many frames
    settle_rate_px: float = 1.0  # px per frame: "stopped changing"
    settle_max_px: float = 0.0  # but never with the centroid further than this from s*, px (0: the spray
    # tolerance itself, 0.1 d at the spray height, fx·0.1/2.8 px), nor the size further than the height tolerance:
    # no rule opens the nozzle where the spray could not be effective
    # reach + converge + spray
    min_window_time: float = setting(1.2, "a crop must stay reachable this long to be started", unit="s",
                                     range=(0.0, 10.0))
    # marked "skipped: cannot be finished in the window", so the arm goes for the next one in time
    acquire_deadline: float = setting(1.0, "a crop not yet in view with less than this left in its reachable "
                                      "window is skipped (0: off)", unit="s", range=(0.0, 10.0))
    joint_margin: float = setting(0.05, "reachable window: every joint this far inside its range", unit="rad",
                                  range=(0.0, 0.5))
    preposition_speed: float = setting(0.6, "pre-positioning speed bound", unit="m/s", range=(0.01, 2.0))
    # Lockstep: the frame period + 10 ms, plus the motor lag. The rendezvous acts on the nozzle position predicted
    # that far ahead from the twists already sent (a Smith predictor), so it brakes in time
    latency: float = setting(0.075, "from a frame's exposure to its command taking effect; the rendezvous "
                             "predicts the nozzle that far ahead (0: off)", unit="s", range=(0.0, 1.0))
    # below the arm's ~1.8 m/s² along the row
    rendezvous_accel: float = setting(1.2, "braking of the rendezvous", unit="m/s²", range=(0.1, 10.0))
    rendezvous_gain: float = setting(6.0, "linear zone of the rendezvous near its aim", unit="1/s",
                                     range=(0.1, 50.0))
    # the measured latency (`measured_latency`, set by the shell: the frame -> command time plus the driver's
    # measured command -> effect delay) once there is one; `latency` until then
    measure_latency: bool = setting(True, "use the measured frame -> effect latency for the rendezvous' prediction "
                                    "(`latency` until there is one)")
    plan_alpha1: float = 0.0  # α1 of the plans this task makes (0: the PotentialFieldParams' own)
    plan_step_max: float = 0.0  # ε_max of the plans, m (0: the PotentialFieldParams' own)
    acquire_gate: float = 0.45  # image fraction: a blob further than this from the crop's predicted pixel is not it
    default_diameter: float = setting(0.045, "leaf diameter when the scene camera gives none", unit="m",
                                      range=(0.005, 0.5))
    forget_after: float = 10.0  # s without a sighting before a crop is dropped from memory


@dataclass
class CropMemory:
    crop_id: int
    position: np.ndarray  # base_link, at `stamp`
    diameter: float
    stamp: float
    outcome: str | None = None  # None: still to do; "sprayed" or "aborted: <reason>"

    def predicted(self, t: float, v_platform: np.ndarray) -> np.ndarray:
        return self.position - np.asarray(v_platform) * (t - self.stamp)


@dataclass
class FeatureObservation:
    stamp: float
    status: int
    s: np.ndarray  # (xg, yg, s3) px
    enclosing_diameter: float  # px

    def check(self, camera: PinholeCamera) -> None:
        """InvalidInputError unless every field the task reads is finite and physically possible for `camera`:
        a centroid in the image, a size and an enclosing diameter of at least a pixel and at most twice the image's
        diagonal. A blob marked NO_TARGET carries nothing to check."""
        if self.status not in (STATUS_OK, STATUS_NO_TARGET, STATUS_TOUCHES_BORDER):
            raise InvalidInputError(f"unknown feature status {self.status}")
        if not np.isfinite(self.stamp):
            raise InvalidInputError(f"features have a non-finite stamp {self.stamp}")
        if self.status == STATUS_NO_TARGET:
            return
        s = np.asarray(self.s, dtype=float)
        if s.shape != (3,) or not np.all(np.isfinite(s)) or not np.isfinite(self.enclosing_diameter):
            raise InvalidInputError(f"features must be finite: s = {s.tolist()}, enclosing diameter "
                                    f"{self.enclosing_diameter}")
        diag = float(np.hypot(camera.width, camera.height))
        if not (0.0 <= s[0] <= camera.width and 0.0 <= s[1] <= camera.height):
            raise InvalidInputError(f"centroid ({s[0]:.4g}, {s[1]:.4g}) px lies outside the "
                                    f"{camera.width}x{camera.height} image")
        for name, value in (("size s3", s[2]), ("enclosing diameter", self.enclosing_diameter)):
            if not 1.0 <= value <= 2.0 * diag:
                raise InvalidInputError(f"{name} {value:.4g} px is not in [1, {2.0 * diag:.0f}] px")


@dataclass
class Decision:
    state: str
    reason: str
    crop_id: int
    nozzle_open: bool
    twist: np.ndarray  # camera twist (vx, vy, vz[, ωz]) in hand_camera_optical
    s_star: np.ndarray | None = None
    waypoint: np.ndarray | None = None
    plan: object = None
    replanned: bool = False
    events: list = field(default_factory=list)  # (state, reason, crop_id) transitions during this step


def desired_features(camera: PinholeCamera, diameter: float, shape_ratio: float) -> np.ndarray:
    """s* that puts the nozzle over the leaf's centroid at h − h1 = 2.8 d.

    At that height the camera (level with the nozzle) sees the leaf at depth Z* = 2.8 d, and the spot under the
    nozzle is imaged at (cx + fx·nx/Z*, cy + fy·ny/Z*), (nx, ny) the nozzle in the optical frame. For the size,
    the leaf's enclosing diameter then images as fx·d/Z* = fx/2.8 px whatever the leaf's size, so with the
    measured, scale-free ratio s3/d_px of this leaf, s3* = ratio·fx/2.8: the height follows the leaf's own
    diameter, not an average shape (the paper's fixed s3* assumes every leaf has the same shape).
    """
    if not diameter > 0 or not shape_ratio > 0:
        raise InvalidInputError(f"diameter and shape ratio must be positive ({diameter}, {shape_ratio})")
    z = HEIGHT_FACTOR * diameter
    return np.array([camera.cx + camera.fx * NOZZLE_IN_CAMERA[0] / z,
                     camera.cy + camera.fy * NOZZLE_IN_CAMERA[1] / z,
                     shape_ratio * camera.fx / HEIGHT_FACTOR])


class SprayTask:
    def __init__(self, config: TaskConfig, robot_arm: ArmOnRobot, camera: PinholeCamera,
                 pf_params: PotentialFieldParams, tool_yaw: float):
        self.cfg = config
        self.robot_arm = robot_arm
        self.camera = camera
        changes = {k: v for k, v in (("alpha1", config.plan_alpha1), ("step_max", config.plan_step_max)) if v > 0}
        self.pf_params = replace(pf_params, **changes) if changes else pf_params
        self.tool_yaw = tool_yaw  # heading of the tool in the arm frame, held through the run (dof = 3)
        self.crops: dict[int, CropMemory] = {}
        self.state, self.reason, self.crop_id = IDLE, "start", -1
        self.servo: VisualServo | None = None
        self._state_since = 0.0
        self._last_valid = -np.inf
        self._good_frames = 0
        self._shape_ratio, self._ratio_frames, self._diameter, self._hand_diameter = None, 0, None, None
        self._errors: list = []
        self._spray_start = None
        self._sent: deque = deque(maxlen=32)  # (t, camera velocity in base_link) of the twists returned
        self._v_now = None  # the camera's measured velocity at this frame, base_link
        self.outcomes: list = []  # (crop_id, outcome, t)
        # s, the frame -> effect latency as measured by the stack (None: not yet); see `latency`
        self.measured_latency: float | None = None
        self.input_errors = 0  # feature observations rejected by FeatureObservation.check
        self.last_input_error = ""

    @property
    def latency(self) -> float:
        """s from a frame to its command taking effect: as measured (`measured_latency`), else the configured.

        The measurement is split where each part can be seen: the frame -> command time where the twist is sent,
        and the command -> effect delay by the driver, which sees its own commands and the joints' response
        (spray_core.delay). A fit of the twists against the camera's motion here would fold the driver's
        acceleration limit into the delay (tried: 80-200 ms in lockstep instead of the 73 ms of a frame + 10 ms +
        the motor lag, and 5 of 48 leaves fewer sprayed at 0.275 m/s)."""
        if self.cfg.measure_latency and self.measured_latency is not None and self.cfg.latency > 0:
            return float(self.measured_latency)
        return self.cfg.latency

    def fail(self, t: float, reason: str) -> Decision:
        """Planning failed for this frame (an error in the cores): the crop is aborted, the nozzle closed, the arm
        stopped by a zero twist; the next frame selects the next crop."""
        events: list = []
        crop_id = self.crop_id
        if self.state in (PREPOSITION, TARGET, SPRAY):
            self._enter(ABORT, f"planning failed: {reason}", t, events)
            self._finish(f"aborted: planning failed ({reason})", t, events)
        return Decision(self.state, self.reason, crop_id, False, np.zeros(3), events=events)

    # ------------------------------------------------------------------------------------------------ crops
    def update_crops(self, crops, stamp: float) -> None:
        """crops: iterable of (id, position (3, base_link), diameter) seen by the scene camera at `stamp`."""
        for cid, pos, diam in crops:
            pos = np.asarray(pos, dtype=float)
            if not np.all(np.isfinite(pos)):
                continue
            mem = self.crops.get(int(cid))
            d = float(diam) if np.isfinite(diam) and diam > 0 else self.cfg.default_diameter
            if mem is None:
                self.crops[int(cid)] = CropMemory(int(cid), pos, d, stamp)
            elif stamp >= mem.stamp:
                mem.position, mem.diameter, mem.stamp = pos, d, stamp

    def _window(self, crop: CropMemory):
        z_nozzle = crop.position[2] + HEIGHT_FACTOR * crop.diameter
        return self.robot_arm.reachable_window(crop.position[1], z_nozzle, self.tool_yaw, self.cfg.joint_margin)

    def _time_left(self, crop: CropMemory, t: float, v_platform, q=None) -> float:
        """Seconds until the crop's spray pose leaves the reachable window (inf if the platform is still).

        With `q` (the arm is tracking the leaf) the nozzle's own position stands for the crop's: the eye-in-hand
        camera has it under the nozzle, more precisely than the scene camera's prediction."""
        window = self._window(crop)
        if window is None:
            return -np.inf
        x = crop.predicted(t, v_platform)[0] if q is None else self.robot_arm.nozzle_in_base(q)[0, 3]
        vx = float(v_platform[0])
        if vx <= 1e-3:
            return np.inf if x >= window[0] else -np.inf
        return (x - window[0]) / vx

    def _select(self, t: float, v_platform) -> CropMemory | None:
        best = None
        for cid in [c for c, m in self.crops.items() if t - m.stamp > self.cfg.forget_after]:
            if self.crops[cid].outcome is not None or self._time_left(self.crops[cid], t, v_platform) < -5.0:
                del self.crops[cid]  # long gone: keep the memory bounded
        for crop in self.crops.values():
            if crop.outcome is not None:
                continue
            left = self._time_left(crop, t, v_platform)
            if left < self.cfg.min_window_time:
                continue
            x = crop.predicted(t, v_platform)[0]
            if best is None or x < best[0]:
                best = (x, crop)
        return None if best is None else best[1]

    # ------------------------------------------------------------------------------------------------ steps
    def _enter(self, state: str, reason: str, t: float, events: list) -> None:
        self.state, self.reason, self._state_since = state, reason, t
        events.append((state, reason, self.crop_id))

    def _finish(self, outcome: str, t: float, events: list) -> None:
        crop = self.crops.get(self.crop_id)
        if crop is not None and crop.outcome is None:
            crop.outcome = outcome
            self.outcomes.append((self.crop_id, outcome, t))
        self.servo, self._spray_start, self._good_frames = None, None, 0
        self._shape_ratio, self._ratio_frames, self._diameter, self._hand_diameter = None, 0, None, None
        self._errors = []

    def _rendezvous_twist(self, crop: CropMemory, t: float, q, v_platform) -> np.ndarray:
        """Meet the crop time-optimally: arrive over its predicted spray pose moving with it.

        In the crop's frame a rest-to-rest move: the relative velocity min(V, sqrt(2 a e), k e) towards the aim
        (e: the distance left from where the nozzle will be when this command acts), plus the crop's velocity. The
        window's front edge caps the speed forward (braking to a stop there), so a crop still ahead of the window
        is awaited at its front, and the sqrt law itself starts the arm backwards when the crop is v²/2a away:
        it is up to the crop's speed as the crop reaches it."""
        cfg = self.cfg
        v_crop = -np.asarray(v_platform, dtype=float)
        lift = np.array([0.0, 0.0, HEIGHT_FACTOR * crop.diameter])
        aim = crop.predicted(t + self.latency, v_platform) + lift
        nozzle = self.robot_arm.nozzle_in_base(q)[:3, 3] + self.in_flight(t)
        err = aim - nozzle
        dist = float(np.linalg.norm(err))
        rel = min(cfg.preposition_speed + float(np.linalg.norm(v_crop)), np.sqrt(2.0 * cfg.rendezvous_accel * dist),
                  cfg.rendezvous_gain * dist)
        v = v_crop + (rel * err / dist if dist > 1e-9 else 0.0)
        window = self._window(crop)
        if window is not None:
            room = window[1] - nozzle[0]
            v[0] = min(v[0], np.sqrt(2.0 * cfg.rendezvous_accel * max(room, 0.0)), cfg.rendezvous_gain * max(room, 0.0))
        speed = np.linalg.norm(v)
        if speed > cfg.preposition_speed:
            v *= cfg.preposition_speed / speed
        return self.robot_arm.camera_in_base(q)[:3, :3].T @ v

    def _predicted_pixel(self, crop: CropMemory, t: float, q, v_platform) -> np.ndarray | None:
        T = self.robot_arm.camera_in_base(q)
        p_cam = (np.linalg.inv(T) @ np.append(crop.predicted(t, v_platform), 1.0))[:3]
        if p_cam[2] <= 1e-3:
            return None
        return self.camera.project(p_cam[None, :])[0]

    def in_flight(self, t: float) -> np.ndarray:
        """Camera displacement (base_link, m) over the next `latency` s, before this frame's command acts.

        Each command acts `latency` s after its frame, so the camera goes on at its velocity measured with this
        frame (from the joints; without one, the command acting now) plus the changes of the commands sent in the
        last `latency` s (each held until the next one) against the one acting now. Only the changes: a command
        the arm does not follow (a joint held at its limit) must not count as motion."""
        tau = self.latency
        if tau <= 0:
            return np.zeros(3)
        sent = list(self._sent)
        acting = next((v for t_k, v in reversed(sent) if t_k <= t - tau), np.zeros(3))
        disp = (acting if self._v_now is None else self._v_now) * tau
        ends = [t_k for t_k, _ in sent[1:]] + [t] if sent else []
        for (t_k, v_k), t_end in zip(sent, ends, strict=True):
            overlap = min(t_end, t) - max(t_k, t - tau)
            if overlap > 0:
                disp += overlap * (v_k - acting)
        return disp

    def step(self, t: float, features: FeatureObservation | None, q, v_platform, v_camera=None) -> Decision:
        """One decision for the frame at time t (s), recorded for the latency prediction (see `_step`)."""
        R_cam = self.robot_arm.camera_in_base(np.asarray(q, dtype=float))[:3, :3]
        self._v_now = None if v_camera is None else R_cam @ np.asarray(v_camera, dtype=float)[:3]
        if features is not None:
            try:
                features.check(self.camera)
            except InvalidInputError as exc:  # never planned on: as if the frame held nothing (counted)
                self.input_errors += 1
                self.last_input_error = str(exc)
                features = None
        d = self._step(t, features, q, v_platform, v_camera)
        if self._sent and t < self._sent[-1][0]:
            self._sent.clear()  # time went backwards (a replay restarted): the old commands are no history
        self._sent.append((t, R_cam @ np.asarray(d.twist, dtype=float)[:3]))
        return d

    def _step(self, t: float, features: FeatureObservation | None, q, v_platform, v_camera=None) -> Decision:
        """One decision for the frame at time t (s). v_platform: the platform's velocity over the ground in
        base_link (from the scene camera); v_camera: the camera's current velocity in its frame (for the plan)."""
        q = np.asarray(q, dtype=float)
        v_platform = np.asarray(v_platform, dtype=float)
        events: list = []
        fresh = features is not None and t - features.stamp <= self.cfg.feature_max_age
        valid = fresh and features.status == STATUS_OK and features.enclosing_diameter > 0
        # A blob cut by the image border has biased moments: good enough to acquire the leaf, never to spray on,
        # to call converged or to servo on, below.
        usable = valid or (fresh and features.status == STATUS_TOUCHES_BORDER and features.enclosing_diameter > 0)
        if usable:
            self._last_valid = t
        crop = self.crops.get(self.crop_id)

        if self.state in (PREPOSITION, TARGET, SPRAY) and crop is not None:
            if self._time_left(crop, t, v_platform, q if self.state != PREPOSITION else None) < 0:
                was_spraying = self.state == SPRAY
                self._enter(ABORT, "crop left the workspace" + (" during the spray" if was_spraying else ""),
                            t, events)
                self._finish("aborted: left workspace", t, events)
                crop = None
        if (self.state == PREPOSITION and crop is not None and self.cfg.acquire_deadline > 0
                and self._time_left(crop, t, v_platform) < self.cfg.acquire_deadline):
            self._enter(ABORT, f"skipped: not in view with {self.cfg.acquire_deadline:.2f} s left in the window, "
                        "cannot be finished", t, events)
            self._finish("skipped: cannot be finished in the window", t, events)
            crop = None
        if self.state in (IDLE, RELEASE, ABORT) or crop is None:
            nxt = self._select(t, v_platform)
            self.crop_id = -1 if nxt is None else nxt.crop_id
            crop = nxt
            if nxt is None:
                if self.state != IDLE:
                    self._enter(IDLE, "no crop ahead within reach", t, events)
            else:
                self._enter(PREPOSITION, f"next crop {nxt.crop_id} at x={nxt.predicted(t, v_platform)[0]:.3f} m",
                            t, events)

        if self.state == IDLE or crop is None:
            return Decision(self.state, self.reason, -1, False, np.zeros(3), events=events)

        if self.state == PREPOSITION:
            if usable:
                pix = self._predicted_pixel(crop, t, q, v_platform)
                gate = self.cfg.acquire_gate * max(self.camera.width, self.camera.height)
                if pix is not None and np.linalg.norm(features.s[:2] - pix) < gate:
                    self.servo = VisualServo(self.camera, self.cfg.method, self.cfg.servo_gain, self.pf_params)
                    self._good_frames = 0
                    self._enter(TARGET, f"crop {crop.crop_id} in view at ({features.s[0]:.0f}, {features.s[1]:.0f})",
                                t, events)
            if self.state == PREPOSITION:
                return Decision(PREPOSITION, self.reason, crop.crop_id, False,
                                self._rendezvous_twist(crop, t, q, v_platform), events=events)

        # TARGET or SPRAY: the visual servo.
        if self.state == SPRAY and not valid:
            self._enter(ABORT, "target lost during the spray: nozzle closed", t, events)
            self._finish("aborted: lost target", t, events)
            return Decision(ABORT, self.reason, crop.crop_id, False, np.zeros(3), events=events)
        if not usable:
            if t - self._last_valid > self.cfg.lost_timeout:
                self.servo = None
                self._enter(PREPOSITION, "target lost: re-acquiring", t, events)
                return Decision(PREPOSITION, self.reason, crop.crop_id, False,
                                self._rendezvous_twist(crop, t, q, v_platform), events=events)
            # A short gap: keep moving with the crop, nozzle closed.
            R_cam = self.robot_arm.camera_in_base(q)[:3, :3]
            return Decision(self.state, self.reason, crop.crop_id, False, R_cam.T @ -v_platform, events=events)

        # The leaf is still sweeping into view: its blob, cut by the border, has the visible part's centroid and a
        # fraction of its size, and a servo on them drove the camera at the leaf (closing at the platform's speed
        # plus its own) and past it. The rendezvous that brought the arm here goes on until the leaf is wholly in
        # view (PLANNER_DECISIONS.md §9).
        if not valid:
            return Decision(self.state, self.reason, crop.crop_id, False,
                            self._rendezvous_twist(crop, t, q, v_platform), events=events)

        # s* for this leaf, from its shape ratio s3/d_px averaged over its first valid frames and its diameter d:
        # the scene camera's (4 % RMS off) blended with the hand camera's d_px·(z_camera − z_leaf)/fx over the
        # same frames (2.7 % RMS, z_leaf from the parallax): d sets the spray depth 2.8 d, and the nozzle's image
        # point moves by fx·|n|/Z·Δd/d ≈ 4-8 px per 4 % of d. Then held, so the plan's goal does not wander.
        if self._diameter is None:
            self._diameter = crop.diameter
        if valid and self._ratio_frames < self.cfg.shape_frames:
            ratio = features.s[2] / features.enclosing_diameter
            n = self._ratio_frames
            self._shape_ratio = ratio if n == 0 else (n * self._shape_ratio + ratio) / (n + 1)
            w = self.cfg.hand_diameter_weight
            z_above = self.robot_arm.camera_in_base(q)[2, 3] - crop.position[2]
            if w > 0 and z_above > 0:
                d_hand = features.enclosing_diameter * z_above / self.camera.fx
                self._hand_diameter = d_hand if n == 0 or self._hand_diameter is None else \
                    (n * self._hand_diameter + d_hand) / (n + 1)
                self._diameter = (1.0 - w) * crop.diameter + w * self._hand_diameter
            self._ratio_frames += 1
        if self._shape_ratio is None:
            self._shape_ratio = features.s[2] / features.enclosing_diameter
        s_star = desired_features(self.camera, self._diameter, self._shape_ratio)
        depth = self.camera.fx * self._diameter / features.enclosing_diameter
        R_cam = self.robot_arm.camera_in_base(q)[:3, :3]
        v_c = np.zeros(3) if v_camera is None else np.asarray(v_camera, dtype=float)[:3]
        v_t = R_cam.T @ -v_platform
        arm_iface = self.robot_arm.joint_interface(q, -v_platform, self.pf_params.visual_period, self.pf_params.dof)
        out = self.servo.command(t, features.s, s_star, depth, v_t, v_c, arm_iface)
        err = feature_error(features.s, s_star)
        tol_px = self.cfg.converge_px
        if (self.cfg.converge_px_hurried > 0 and self.state == TARGET and self._time_left(crop, t, v_platform, q)
                < self.cfg.spray_duration + self.cfg.hurry_time):
            tol_px = max(tol_px, self.cfg.converge_px_hurried)
        converged = np.max(np.abs(err[:2])) < tol_px and abs(err[2]) < self.cfg.converge_size * s_star[2]

        if self.state == TARGET:
            if converged and self.cfg.converge_rate_px > 0 and self._errors:
                converged = bool(np.max(np.abs(err[:2] - self._errors[-1])) < self.cfg.converge_rate_px)
            self._good_frames = self._good_frames + 1 if (converged and valid) else 0
            # Settled: the servo has done what it can (the baseline's steady lag, a leaf held off by a constraint).
            self._errors.append(err[:2].copy() if valid else np.full(2, np.inf))
            recent = self._errors[-self.cfg.settle_frames:]
            settle_px = self.cfg.settle_max_px or SPRAY_TOLERANCE * self.camera.fx / HEIGHT_FACTOR
            settled = (len(recent) == self.cfg.settle_frames and np.all(np.isfinite(recent))
                       and np.max(np.abs(np.diff(recent, axis=0))) < self.cfg.settle_rate_px
                       and np.max(np.abs(recent[-1])) < settle_px
                       and abs(err[2]) < HEIGHT_TOLERANCE * s_star[2])
            if settled and not converged:
                self._good_frames = self.cfg.converge_frames
                why = f"settled (error {err[0]:+.1f}, {err[1]:+.1f} px, size {err[2]:+.1f} px)"
            else:
                why = f"converged (error {err[0]:+.1f}, {err[1]:+.1f} px, size {err[2]:+.1f} px)"
            late = self._time_left(crop, t, v_platform, q) < self.cfg.spray_duration + 0.05
            if self._good_frames >= self.cfg.converge_frames and late:
                self._enter(ABORT, "converged too late: the crop would leave the workspace during the spray",
                            t, events)
                self._finish("aborted: late", t, events)
                return Decision(ABORT, self.reason, crop.crop_id, False, v_t, events=events)
            if self._good_frames >= self.cfg.converge_frames:
                self._spray_start = t
                self._enter(SPRAY, why, t, events)
            elif t - self._state_since > self.cfg.target_timeout:
                self._enter(ABORT, f"no convergence within {self.cfg.target_timeout:.1f} s", t, events)
                self._finish("aborted: timeout", t, events)
                return Decision(ABORT, self.reason, crop.crop_id, False, v_t, events=events)
        if self.state == SPRAY and t - self._spray_start >= self.cfg.spray_duration:
            self._enter(RELEASE, f"sprayed {self.cfg.spray_duration:.2f} s", t, events)
            self._finish("sprayed", t, events)
            return Decision(RELEASE, self.reason, crop.crop_id, False, out.twist, s_star, out.waypoint,
                            out.plan, out.replanned, events)
        return Decision(self.state, self.reason, crop.crop_id, self.state == SPRAY, out.twist, s_star,
                        out.waypoint, out.plan, out.replanned, events)
