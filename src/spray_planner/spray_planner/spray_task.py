"""The spray task as an explicit state machine (no ROS): which crop, pre-position, target, spray, release.

    IDLE ──crop ahead──▶ PREPOSITION ──leaf in view──▶ TARGET ──converged──▶ SPRAY ──0.5 s──▶ RELEASE ─▶ next
                          ▲      │                        │  │  ▲              │ │
                          └lost──┘◀────────lost───────────┘  │  └─off the leaf─┘ │
                                                             └timeout/left──▶ ABORT ◀──lost/left──┘

One handler per state (`SprayTask._handlers`); the step itself only checks the inputs and the rule common to every
state with a crop (one whose spray pose has left the reachable window is aborted). The handlers compose three
parts, each in its module: the crop memory (`crop_memory.Crops`: the crops seen, predicted from the platform
velocity once the scene camera has lost them, their reachable windows, the next crop), the approach
(`approach.Approach`: the rendezvous with the crop and its latency prediction, the acquisition gate) and the
targeting rules (`targeting.Targeting`: s* for the leaf and the test that starts the spray); the visual servo is
`servo.VisualServo`.

A crop is started only with `min_window_time` left in its reachable window, and one still not in view with less
than `acquire_deadline` left is skipped ("skipped: cannot be finished in the window"), so that at high platform
speeds the arm goes for the next crop in time instead of chasing one it cannot finish and missing both.

In TARGET the rendezvous goes on, aimed from the eye-in-hand view, until the leaf is within `handover_px` of s*
(then the servo); a spray thrown off the leaf by a jolt (`respray_px`) closes the nozzle and the leaf is
converged on and sprayed anew, up to `max_sprays` sprays (PLANNER_DECISIONS.md §9.10-9.11).

Every step returns a `Decision`: the camera twist to command, whether the nozzle is open, the state and the
reason for it, so a run can be audited. The nozzle is open only in SPRAY, and only while the features of the
tracked leaf are fresh and valid; anything else closes it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.features import STATUS_NO_TARGET, STATUS_OK, STATUS_TOUCHES_BORDER
from spray_core.methods import MPC_SERVO

from .approach import Approach
from .arm_bridge import ArmOnRobot
from .crop_memory import REASSIGNED, CropMemory, Crops
from .image_delay import HandDelay, SceneDelay
from .mpc_servo import Lead
from .potential_field import PotentialFieldParams, feature_error
from .servo import ServoOutput, VisualServo
from .targeting import COMPUTED_POSE, HEIGHT_TOLERANCE, SprayPose, Targeting
from .task_config import TaskConfig


class TaskState(enum.StrEnum):
    """The task's states. Their values are the strings SprayTaskState.state carries (bags, the evaluator), and
    a state compares equal to its string."""

    IDLE = "IDLE"
    PREPOSITION = "PREPOSITION"
    TARGET = "TARGET"
    SPRAY = "SPRAY"
    RELEASE = "RELEASE"
    ABORT = "ABORT"


IDLE, PREPOSITION, TARGET, SPRAY, RELEASE, ABORT = (
    TaskState.IDLE,
    TaskState.PREPOSITION,
    TaskState.TARGET,
    TaskState.SPRAY,
    TaskState.RELEASE,
    TaskState.ABORT,
)
ACTIVE = (PREPOSITION, TARGET, SPRAY)  # the states with a crop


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
            raise InvalidInputError(
                f"features must be finite: s = {s.tolist()}, enclosing diameter {self.enclosing_diameter}"
            )
        diag = float(np.hypot(camera.width, camera.height))
        if not (0.0 <= s[0] <= camera.width and 0.0 <= s[1] <= camera.height):
            raise InvalidInputError(
                f"centroid ({s[0]:.4g}, {s[1]:.4g}) px lies outside the {camera.width}x{camera.height} image"
            )
        for name, value in (("size s3", s[2]), ("enclosing diameter", self.enclosing_diameter)):
            if not 1.0 <= value <= 2.0 * diag:
                raise InvalidInputError(f"{name} {value:.4g} px is not in [1, {2.0 * diag:.0f}] px")


@dataclass
class Decision:
    state: TaskState
    reason: str
    crop_id: int
    nozzle_open: bool
    twist: np.ndarray  # camera twist (vx, vy, vz[, ωz]) in hand_camera_optical
    s_star: np.ndarray | None = None
    waypoint: np.ndarray | None = None
    plan: object = None
    replanned: bool = False
    events: list = field(default_factory=list)  # (state, reason, crop_id) transitions during this step


@dataclass
class _Frame:
    """One step's inputs, and what the task makes of the features."""

    t: float
    features: FeatureObservation | None
    q: np.ndarray
    v_platform: np.ndarray  # the platform's velocity over the ground, base_link
    v_camera: np.ndarray | None  # the camera's current velocity, its own frame
    valid: bool  # fresh features of a whole leaf blob: to servo and to spray on
    usable: bool  # valid, or a fresh blob cut by the image border: its moments are biased, enough to acquire it
    events: list = field(default_factory=list)  # the transitions of this step


@dataclass
class _Servoing:
    """The servo's answer for this frame."""

    out: ServoOutput
    s_star: np.ndarray
    v_t: np.ndarray  # the crop's velocity relative to the arm, camera frame (the feed-forward)


class SprayTask:
    def __init__(
        self,
        config: TaskConfig,
        robot_arm: ArmOnRobot,
        camera: PinholeCamera,
        pf_params: PotentialFieldParams,
        tool_yaw: float,
        pose: SprayPose = COMPUTED_POSE,
    ):
        self.cfg = config
        self.pose = pose  # the spray pose s* is computed for (targeting.py; taught: teach.py)
        self.robot_arm = robot_arm
        self.camera = camera
        changes = {k: v for k, v in (("alpha1", config.plan_alpha1), ("step_max", config.plan_step_max)) if v > 0}
        self.pf_params = replace(pf_params, **changes) if changes else pf_params
        self.memory = Crops(config, robot_arm, tool_yaw, pose.height_factor)
        self.approach = Approach(config, robot_arm, camera, self.memory)
        self.target = Targeting(config, camera, pose)  # of the current crop
        self.state, self.reason, self.crop_id = IDLE, "start", -1
        self.servo: VisualServo | None = None
        self._state_since = 0.0
        self._last_valid = -np.inf
        self._spray_start = None
        self._handing_over = False  # TARGET still on the rendezvous (`_hand_over`)
        self._sprays = 0  # sprays of the current crop cut short as off the leaf (`_off_the_leaf`)
        self.input_errors = 0  # feature observations rejected by FeatureObservation.check
        # the cameras' exposure -> stamp delays, learnt from the leaves (image_delay.py) unless held
        self.hand_delay = HandDelay()
        self.scene_delay = SceneDelay(config.scene_image_delay)
        self._scene_offsets = None  # the current crop's (offset per hand delay candidate, speed): `_learn_delays`
        self.last_input_error = ""
        self._handlers = {
            IDLE: self._next_crop,
            RELEASE: self._next_crop,
            ABORT: self._next_crop,
            PREPOSITION: self._preposition,
            TARGET: self._target,
            SPRAY: self._spray,
        }

    @property
    def crops(self) -> dict[int, CropMemory]:
        return self.memory.by_id

    @property
    def outcomes(self) -> list:
        """(crop_id, outcome, t) of the crops finished."""
        return self.memory.outcomes

    @property
    def latency(self) -> float:
        """s from a frame to its command taking effect (`Approach.latency`)."""
        return self.approach.latency

    @property
    def measured_latency(self) -> float | None:
        """s, the frame -> effect latency as measured by the stack (None: not yet); set by the shell."""
        return self.approach.measured_latency

    @measured_latency.setter
    def measured_latency(self, value: float | None) -> None:
        self.approach.measured_latency = value

    @property
    def image_delays(self) -> tuple[float, float]:
        """s from exposure to stamp of the (hand, scene) cameras' images, as the task uses them: estimated
        (`estimate_image_delays`, the configured values until the hand's estimate has enough leaves) or held."""
        if not self.cfg.estimate_image_delays:
            return self.cfg.hand_image_delay, self.cfg.scene_image_delay
        hand = self.hand_delay.estimate
        return (self.cfg.hand_image_delay if hand is None else hand), self.scene_delay.delay

    def update_crops(self, crops, stamp: float, complete: bool = False) -> None:
        """crops: iterable of (id, position (3, base_link), diameter) seen by the scene camera at `stamp` (the
        image's, dated back by the scene camera's delay); `complete`: the crop scheduler's whole share for this arm
        (`Crops.update`): a crop missing from it went to another arm, and the current one is aborted at the next
        step."""
        self.memory.update(crops, stamp - self.image_delays[1], complete)

    def fail(self, t: float, reason: str) -> Decision:
        """Planning failed for this frame (an error in the cores): the crop is aborted, the nozzle closed, the arm
        stopped by a zero twist; the next frame selects the next crop."""
        events: list = []
        crop_id = self.crop_id
        if self.state in ACTIVE:
            self._enter(ABORT, f"planning failed: {reason}", t, events)
            self._finish(f"aborted: planning failed ({reason})", t)
        return Decision(self.state, self.reason, crop_id, False, np.zeros(3), events=events)

    def step(
        self, t: float, features: FeatureObservation | None, q, v_platform, v_camera=None, q_stamp=None
    ) -> Decision:
        """One decision for the frame at time t (s). v_platform: the platform's velocity over the ground in
        base_link (from the scene camera); v_camera: the camera's current velocity in its frame (for the plan);
        q_stamp: when q was measured (default t; a node plans on the latest joint state, which can be younger than
        the frame). The twist returned is recorded for the latency prediction."""
        T_cam = self.robot_arm.camera_in_base(np.asarray(q, dtype=float))
        # the camera's pose history is kept at the joints' own times: the delays are judged against it
        self.approach.observe(t if q_stamp is None else float(q_stamp), T_cam, v_camera, v_platform)
        self.approach.image_delay = self.image_delays[0]
        d = self._step(t, self._checked(features), q, v_platform, v_camera)
        self.approach.record(t, T_cam[:3, :3] @ np.asarray(d.twist, dtype=float)[:3])
        return d

    def _checked(self, features: FeatureObservation | None) -> FeatureObservation | None:
        if features is None:
            return None
        try:
            features.check(self.camera)
        except InvalidInputError as exc:  # never planned on: as if the frame held nothing (counted)
            self.input_errors += 1
            self.last_input_error = str(exc)
            return None
        return features

    def _step(self, t: float, features: FeatureObservation | None, q, v_platform, v_camera) -> Decision:
        f = self._frame(t, features, q, v_platform, v_camera)
        if f.usable:
            self._last_valid = t
        crop = self.crops.get(self.crop_id)
        if crop is not None and self.state in ACTIVE and crop.outcome == REASSIGNED:
            self._enter(ABORT, "crop re-assigned to another arm", f.t, f.events)
            self._finish(REASSIGNED, f.t)
            crop = None
        if crop is not None and self.state in ACTIVE and self._left_window(f, crop):
            crop = None
        return self._handlers[self.state](f, crop)

    def _frame(self, t: float, features: FeatureObservation | None, q, v_platform, v_camera) -> _Frame:
        # A blob cut by the image border has biased moments: good enough to acquire the leaf, never to spray on,
        # to call converged or to servo on.
        sized = (
            features is not None and t - features.stamp <= self.cfg.feature_max_age and features.enclosing_diameter > 0
        )
        valid = sized and features.status == STATUS_OK
        usable = valid or (sized and features.status == STATUS_TOUCHES_BORDER)
        return _Frame(
            t, features, np.asarray(q, dtype=float), np.asarray(v_platform, dtype=float), v_camera, valid, usable
        )

    # ------------------------------------------------------------------------------------------ transitions
    def _enter(self, state: TaskState, reason: str, t: float, events: list) -> None:
        self.state, self.reason, self._state_since = state, reason, t
        events.append((state, reason, self.crop_id))

    def _finish(self, outcome: str, t: float) -> None:
        """The current crop is done (sprayed, aborted or skipped): its outcome recorded, its servo and targeting
        dropped."""
        self.memory.finish(self.crop_id, outcome, t)
        self.servo, self._spray_start, self._sprays = None, None, 0
        self._end_delays()
        self.target = Targeting(self.cfg, self.camera, self.pose)

    def _left_window(self, f: _Frame, crop: CropMemory) -> bool:
        """A crop whose spray pose has left the reachable window is aborted, in any state with a crop."""
        if self.memory.time_left(crop, f.t, f.v_platform, f.q if self.state != PREPOSITION else None) < 0:
            during = " during the spray" if self.state == SPRAY else ""
            self._enter(ABORT, "crop left the workspace" + during, f.t, f.events)
            self._finish("aborted: left workspace", f.t)
            return True
        return False

    def _decide(
        self, f: _Frame, crop_id: int, twist=None, servoing: _Servoing | None = None, nozzle_open: bool = False
    ) -> Decision:
        if servoing is None:
            return Decision(
                self.state, self.reason, crop_id, False, np.zeros(3) if twist is None else twist, events=f.events
            )
        out = servoing.out
        return Decision(
            self.state,
            self.reason,
            crop_id,
            nozzle_open,
            out.twist,
            servoing.s_star,
            out.waypoint,
            out.plan,
            out.replanned,
            f.events,
        )

    # ---------------------------------------------------------------------------------------------- states
    def _next_crop(self, f: _Frame, crop: CropMemory | None = None) -> Decision:
        """IDLE, RELEASE and ABORT (and a state whose crop is gone): pre-position for the next crop, if any."""
        nxt = self.memory.select(f.t, f.v_platform)
        self.crop_id = -1 if nxt is None else nxt.crop_id
        if nxt is None:
            if self.state != IDLE:
                self._enter(IDLE, "no crop ahead within reach", f.t, f.events)
            return self._decide(f, -1)
        self._enter(
            PREPOSITION, f"next crop {nxt.crop_id} at x={nxt.predicted(f.t, f.v_platform)[0]:.3f} m", f.t, f.events
        )
        return self._acquire(f, nxt)

    def _preposition(self, f: _Frame, crop: CropMemory | None) -> Decision:
        """PREPOSITION: a crop not yet in view by its acquire deadline is skipped; else go on acquiring it."""
        if crop is None:
            return self._next_crop(f)
        deadline = self.cfg.acquire_deadline
        if deadline > 0 and self.memory.time_left(crop, f.t, f.v_platform) < deadline:
            self._enter(
                ABORT,
                f"skipped: not in view with {deadline:.2f} s left in the window, cannot be finished",
                f.t,
                f.events,
            )
            self._finish("skipped: cannot be finished in the window", f.t)
            return self._next_crop(f)
        return self._acquire(f, crop)

    def _acquire(self, f: _Frame, crop: CropMemory) -> Decision:
        """The rendezvous with the crop until its leaf is in view where the crop is predicted: then TARGET, on
        this frame already."""
        if f.usable and self.approach.in_view(crop, f.features.s, f.t, f.q, f.v_platform):
            self.servo = VisualServo(self.camera, self.cfg.method, self.cfg.servo_gain, self.pf_params)
            self.target.good_frames = 0
            self._handing_over = self.cfg.handover_px > 0
            s = f.features.s
            self._enter(TARGET, f"crop {crop.crop_id} in view at ({s[0]:.0f}, {s[1]:.0f})", f.t, f.events)
            return self._target(f, crop)
        return self._decide(f, crop.crop_id, self.approach.twist(crop, f.t, f.q, f.v_platform))

    def _target(self, f: _Frame, crop: CropMemory | None) -> Decision:
        """TARGET: servo on the leaf until the targeting rules start the spray; abort on converging too late for
        a whole spray, or not within `target_timeout`."""
        if crop is None:
            return self._next_crop(f)
        if not f.usable:
            return self._gap(f, crop)
        if not f.valid:
            # The leaf is still sweeping into view: its blob, cut by the border, has the visible part's centroid and
            # a fraction of its size, and a servo on them drove the camera at the leaf (closing at the platform's
            # speed plus its own) and past it. The rendezvous that brought the arm here goes on until the leaf is
            # wholly in view (PLANNER_DECISIONS.md §9.7).
            return self._decide(f, crop.crop_id, self.approach.twist(crop, f.t, f.q, f.v_platform))
        servoing = self._servo(f, crop)
        self._learn_delays(f, crop)
        if self._handing_over:
            servoing = self._hand_over(f, crop, servoing)
        time_left = self.memory.time_left(crop, f.t, f.v_platform, f.q)
        braking_px = 0.0
        if self.cfg.converge_stop_accel > 0:  # px per frame² at the leaf's depth
            depth = self.target.depth(f.features.enclosing_diameter)
            braking_px = self.cfg.converge_stop_accel * self.camera.fx / depth * self.pf_params.visual_period**2
        why = self.target.ready(f.features.s, servoing.s_star, time_left, braking_px)
        if why is not None and time_left < self.cfg.spray_duration + 0.05:
            self._enter(ABORT, "converged too late: the crop would leave the workspace during the spray", f.t, f.events)
            self._finish("aborted: late", f.t)
            return self._decide(f, crop.crop_id, servoing.v_t)
        if why is not None:
            self._spray_start = f.t
            self._enter(SPRAY, why, f.t, f.events)
            return self._spraying(f, crop, servoing)
        if f.t - self._state_since > self.cfg.target_timeout:
            self._enter(ABORT, f"no convergence within {self.cfg.target_timeout:.1f} s", f.t, f.events)
            self._finish("aborted: timeout", f.t)
            return self._decide(f, crop.crop_id, servoing.v_t)
        return self._decide(f, crop.crop_id, servoing=servoing)

    def _hand_over(self, f: _Frame, crop: CropMemory, servoing: _Servoing) -> _Servoing:
        """While the leaf's centroid is further than `handover_px` from s*, the rendezvous goes on (time-optimal,
        braking in time), aimed at the spray pose the eye-in-hand camera sees rather than the scene camera's
        prediction; then, for good, the visual servo, with a plan made from there."""
        err = feature_error(f.features.s, servoing.s_star)
        if np.max(np.abs(err[:2])) <= self.cfg.handover_px:
            self._handing_over = False
            self.servo.reset()  # its plan started from the first view: plan anew from here
            return self._servo(f, crop, servoing.s_star)
        aim = self.approach.measured_aim(
            f.features.s,
            self.target.depth(f.features.enclosing_diameter),
            self.target.diameter,
            f.features.stamp,
            f.t,
            f.q,
            f.v_platform,
        )
        twist = self.approach.meet(aim, crop, f.t, f.q, f.v_platform)
        return _Servoing(ServoOutput(twist, servoing.s_star, False, None), servoing.s_star, servoing.v_t)

    def _gap(self, f: _Frame, crop: CropMemory) -> Decision:
        """TARGET without usable features: a short gap keeps moving with the crop, nozzle closed; after
        `lost_timeout` the leaf is lost, to be re-acquired from PREPOSITION."""
        if f.t - self._last_valid > self.cfg.lost_timeout:
            self.servo = None
            self._enter(PREPOSITION, "target lost: re-acquiring", f.t, f.events)
            return self._decide(f, crop.crop_id, self.approach.twist(crop, f.t, f.q, f.v_platform))
        R_cam = self.robot_arm.camera_in_base(f.q)[:3, :3]
        return self._decide(f, crop.crop_id, R_cam.T @ -f.v_platform)

    def _spray(self, f: _Frame, crop: CropMemory | None) -> Decision:
        """SPRAY: go on servoing with the nozzle open while the features stay valid; anything else aborts."""
        if crop is None:
            return self._next_crop(f)
        if not f.valid:
            self._enter(ABORT, "target lost during the spray: nozzle closed", f.t, f.events)
            self._finish("aborted: lost target", f.t)
            return self._decide(f, crop.crop_id)
        servoing = self._servo(f, crop)
        self._learn_delays(f, crop)
        self.target.observe(f.features.s, servoing.s_star)  # a cut spray's next TARGET frame sees this one's error
        off = self._off_the_leaf(f, servoing)
        if off is not None:
            # A jolt has thrown the spot off the leaf: this spray cannot be effective any more, so the nozzle
            # closes (no chemical on the soil) and the leaf is converged on and sprayed anew while its window
            # allows; an effective spray is one whole spray on target, whatever came before it. Without the time
            # for another spray the arm goes for the next crop at once.
            if self.memory.time_left(crop, f.t, f.v_platform, f.q) < self.cfg.spray_duration + self.cfg.hurry_time:
                self._enter(ABORT, f"spray off the leaf ({off}), no time for another: nozzle closed", f.t, f.events)
                self._finish("aborted: off the leaf", f.t)
                return self._next_crop(f)
            self._sprays += 1
            self.target.good_frames = 0
            self._enter(TARGET, f"spray off the leaf ({off}): nozzle closed, converging anew", f.t, f.events)
            return self._decide(f, crop.crop_id, servoing=servoing)
        return self._spraying(f, crop, servoing)

    def _learn_delays(self, f: _Frame, crop: CropMemory) -> None:
        """A valid frame of the crop's leaf (its s* computed): its ground points for the hand camera's delay, and
        on the first one the scene camera's offset along the row for each candidate hand delay (the one to use
        is known better once this leaf is done: `_end_delays`). image_delay.py."""
        if not self.cfg.estimate_image_delays:
            return
        s, stamp = f.features.s, f.features.stamp
        depth = self.target.depth(f.features.enclosing_diameter)
        candidates = self.hand_delay.candidates
        self.hand_delay.observe(self.approach.ground_points(s, depth, stamp, f.q, candidates))
        if self._scene_offsets is None:
            offsets = [
                crop.predicted(stamp - tau, f.v_platform)[0] - self.approach.seen_leaf(s, depth, stamp, f.q, tau)[0]
                for tau in candidates
            ]
            self._scene_offsets = (np.array(offsets), float(f.v_platform[0]))

    def _end_delays(self) -> None:
        """The crop is done: its leaf's spread joins the hand delay's estimate, then its scene offset at that
        estimate joins the scene delay's."""
        self.hand_delay.end_leaf()
        if self._scene_offsets is not None:
            offsets, speed = self._scene_offsets
            tau = self.image_delays[0]
            self.scene_delay.observe(float(np.interp(tau, self.hand_delay.candidates, offsets)), speed)
        self._scene_offsets = None

    def _off_the_leaf(self, f: _Frame, servoing: _Servoing) -> str | None:
        """Why this SPRAY frame shows the spot off the leaf (the centroid further than `respray_px` from s*, or
        the size, i.e. the height, off by more than the height tolerance), or None; never once the crop has had
        `max_sprays` sprays."""
        if self.cfg.respray_px <= 0 or self._sprays + 1 >= self.cfg.max_sprays:
            return None
        err = feature_error(f.features.s, servoing.s_star)
        if np.max(np.abs(err[:2])) <= self.cfg.respray_px and abs(err[2]) <= HEIGHT_TOLERANCE * servoing.s_star[2]:
            return None
        return f"error {err[0]:+.1f}, {err[1]:+.1f} px, size {err[2]:+.1f} px"

    def _spraying(self, f: _Frame, crop: CropMemory, servoing: _Servoing) -> Decision:
        """The nozzle open for `spray_duration`, then RELEASE: the crop is sprayed."""
        if f.t - self._spray_start >= self.cfg.spray_duration:
            self._enter(RELEASE, f"sprayed {self.cfg.spray_duration:.2f} s", f.t, f.events)
            self._finish("sprayed", f.t)
            # this frame's twist acts as the nozzle's closing does (the same latency): on the way to the next crop
            return self._next_crop(f)
        if f.t + self.cfg.release_lead >= self._spray_start + self.cfg.spray_duration:
            # a twist of this frame acts only after the spray has ended, less the lead
            nxt = self.memory.select(f.t, f.v_platform, exclude=crop.crop_id)
            if nxt is not None:
                twist = self.approach.twist(nxt, f.t, f.q, f.v_platform)
                return Decision(self.state, self.reason, crop.crop_id, True, twist, servoing.s_star, events=f.events)
        return self._decide(f, crop.crop_id, servoing=servoing, nozzle_open=True)

    def _servo(self, f: _Frame, crop: CropMemory, s_star=None) -> _Servoing:
        """The visual servo's twist on the leaf's (valid) features towards its s*, the crop's velocity fed
        forward. `s_star`: this frame's, when already computed (its computation averages the leaf's shape over
        its first frames: once per frame)."""
        s, enclosing = f.features.s, f.features.enclosing_diameter
        T_cam = self.robot_arm.camera_in_base(f.q)
        if s_star is None:
            s_star = self.target.s_star(s, enclosing, crop.diameter, T_cam[2, 3] - crop.position[2])
        depth = self.target.depth(enclosing)
        v_c = np.zeros(3) if f.v_camera is None else np.asarray(f.v_camera, dtype=float)[:3]
        v_t = T_cam[:3, :3].T @ -f.v_platform
        arm = self.robot_arm.joint_interface(f.q, -f.v_platform, self.pf_params.visual_period, self.pf_params.dof)
        lead = self._lead(f, T_cam[:3, :3]) if self.cfg.method == MPC_SERVO else None
        return _Servoing(self.servo.command(f.t, s, s_star, depth, v_t, v_c, arm, f.q, lead), s_star, v_t)

    def _lead(self, f: _Frame, R_cam: np.ndarray) -> Lead:
        """What the MPC servo's model starts from (camera frame): the time from the image's exposure to this
        frame's command acting, the camera's displacement over it (at its measured velocity until now, then the
        commands in flight: `Approach.in_flight`), and its velocity then (the last command sent)."""
        ap = self.approach
        age = max(f.t - (f.features.stamp - ap.image_delay), 0.0)
        v_now = np.zeros(3) if ap.v_now is None else ap.v_now
        displacement = ap.in_flight(f.t) + v_now * age
        velocity = ap.sent[-1][1] if ap.sent else v_now
        return Lead(ap.latency + age, R_cam.T @ displacement, R_cam.T @ velocity)
