"""The arm driver's core (no rclpy): camera twist -> safe joint velocity commands, one control step at a time.

Pipeline of `VelocityDriver.step(t)` (t = the caller's clock in seconds: the node clock, i.e. sim time in lockstep):

1. Watchdog. The command is *fresh* while the last accepted twist was received less than `command_timeout` ago,
   answers a frame (its stamp) at most `max_twist_age` old, and the last joint state was measured (its stamp)
   less than `joint_state_timeout` ago. Otherwise the target is zero: status STALE when the inputs are lost (no
   twist yet, none for the timeout, a rejected twist, stale joint states), LATE when twists do come but answer
   frames older than the bound (a stalled or overloaded chain: such a twist is never executed, and is counted).
   Before any joint state arrived the output is zero and the status HALTED (nothing is known about the arm).
   Inputs are checked on arrival: finite, of the right size and frame, no stamp later than the clock plus
   `future_stamp_tolerance`, and a twist within the plausibility bounds `max_linear_speed`/`max_angular_speed`;
   a rejected input changes nothing of the driver's state but the reason it is stale.
2. Kinematics (`kinematics.twist_to_joint_velocities`): (vx, vy, vz, wz) of the twist in `hand_camera_optical`
   through the reduced 4x4 camera Jacobian (`ArmModel.reduced_camera_jacobian`, camera reference), taken at the
   joints predicted `jacobian_lookahead` ahead at the last output (where the arm will be when the command acts:
   on this rotating arm a straight-line twist needs ever-changing joint speeds, and the Jacobian of the measured
   joints would leave the camera lagging sideways by about J·q̈·delay; the lookahead is the joint state's age
   plus the measured command -> effect delay, see Latency), with damped least
   squares below `singular_threshold`, then the whole vector scaled to QD_MAX (the tool keeps its direction).
   wx and wy cannot be executed (the tool stays level): they are ignored and flagged (`ignored_angular`).
3. Joint-limit caps (`joint_limit_caps`), per joint and only on the velocity *towards* a limit: a braking-distance
   rule for the discrete controller. Joint i may move towards its limit at most at the speed v from which
   decelerating by `limit_braking_fraction * QDD_MAX[i] * h` per control period stops it at `joint_limit_margin`
   inside the limit (holding v for the current period included). The velocity away from a limit is untouched; a joint at
   or past the stop position may only move back. Status DECELERATING_LIMIT while a cap reduces a component;
   HALTED when the caps reduce a non-zero command to zero (pushing into a limit).
4. Acceleration limit (`rate_limit`): the output moves towards the target by at most QDD_MAX[i] * h per joint,
   the change vector being scaled as a whole (direction kept); h = the time since the previous output, clamped
   to [control_period, max(2 control_period, command_timeout)] (an answer to a twist that comes right after a
   timer tick may take one period's step; an output after a longer gap, e.g. the answer to the next frame in
   lockstep where only twists are answered, takes that gap's step, but never more than the timeout's).
5. The caps of step 3 are applied once more to the output (a safety clamp that overrides step 4). With the
   braking rule it does not bind in the discrete model (a cap at distance d - v h is >= v - a_b h, see
   `joint_limit_caps`); it can after a jump of the measured position, and is counted in `limit_overrides`.
6. Near the age bound the held twist only brakes: once its frame is older than `max_twist_age` minus
   `transport_allowance`, the command it gives may leave after the bound (the step may be held up before the
   publish: `at_sending` checks again), so no joint may go faster than in the last output or reverse
   (`no_faster`; counted in `braking_holds`). No command sent on a frame older than the bound does more than
   slow the arm down (what the simulator counts as a stale command). (The bound applied at the step plus a
   control period, as before, braked the arm between most frames at a realtime latency above ~25 ms.)

Guarantee (unit-tested): integrating the outputs over the control period never takes a joint past
`limit - joint_limit_margin`, and consecutive outputs never differ by more than QDD_MAX * h, except through the
safety clamp. After a command stops, the output reaches zero within max_i |qd_i| / QDD_MAX[i] plus one
period of the watchdog tripping.

Times: the caller's clock (node clock: sim time in lockstep). A twist's receipt time runs the watchdog, its stamp
(the image it answers) the age bound; a joint state is dated by its stamp (when it was measured).

Latency (`measure_delay`): the delay from a command to its effect on the joints is estimated online
(`spray_core.delay.DelayEstimator`: the commands sent against the velocities of /joint_states), starting from the
configured `jacobian_lookahead`; the Jacobian is taken that far ahead (plus the joint state's age), and the
joint-limit braking rule plans with a conservative quantile of it (plus the joint state's age, and the time the
backend may hold the last command on its own, `backend_watchdog`, should the driver stall), starting from
`actuation_delay`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from spray_core.arm_model import ACTIVE_JOINTS, CAMERA_FRAME, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, ArmModel
from spray_core.config import setting
from spray_core.delay import DelayEstimator
from spray_core.errors import InvalidInputError, StaleInputError

from .kinematics import twist_to_joint_velocities

# A twist with an empty frame_id is taken as given in the camera frame (planners that leave the header empty).
_ZERO_TOL = 1e-12


class DriverStatus(enum.Enum):
    """What the driver is doing; the node publishes the name as the status message."""

    OK = "OK"
    DECELERATING_LIMIT = "DECELERATING_LIMIT"  # a joint-limit cap reduces the command
    DECELERATING_SINGULARITY = "DECELERATING_SINGULARITY"  # damped least squares is damping
    HALTED = "HALTED"  # zero command: pushing into a limit, no joint state, or an error (output decays to 0)
    STALE = "STALE"  # watchdog, inputs lost: no fresh (accepted) twist or no fresh joint state; decelerating
    LATE = "LATE"  # twists come, but answer frames older than max_twist_age: not executed; decelerating


@dataclass(frozen=True)
class DriverConfig:
    """The driver core's settings (the velocity driver's ROS parameters; the limit arrays are not parameters)."""

    control_rate: float = setting(100.0, "control and publishing rate (node clock)", unit="Hz", range=(1.0, 1000.0))
    command_timeout: float = setting(
        0.05, "without an accepted twist this long the arm decelerates to zero (STALE)", unit="s", range=(0.001, 10.0)
    )
    joint_state_timeout: float = setting(
        0.05, "without /joint_states this long the arm decelerates to zero (STALE)", unit="s", range=(0.001, 10.0)
    )
    joint_limit_margin: float = setting(
        0.02, "commands stop every joint this far inside its limits", unit="rad", range=(0.0, 0.3)
    )
    limit_braking_fraction: float = setting(
        0.5, "share of QDD_MAX the joint-limit braking rule plans with", range=(0.05, 1.0)
    )
    # The frame + 10 ms the simulator models, plus the motor's lag: the joint keeps its speed that long, so the
    # braking rule measures the distance left from where it will be.
    actuation_delay: float = setting(
        0.075,
        "from a command to its effect on the joints (the joint-limit braking rule plans from there)",
        unit="s",
        range=(0.0, 1.0),
    )
    # The command acts that much later, when the arm has moved on (at the last output), and on a rotating arm the
    # same twist needs other joint speeds there (0: at the measured joints).
    jacobian_lookahead: float = setting(
        0.075, "ahead of the measured joints at which the Jacobian is taken", unit="s", range=(0.0, 1.0)
    )
    singular_threshold: float = setting(
        0.02, "smallest singular value of the reduced camera Jacobian below which damping starts", range=(1e-4, 1.0)
    )
    max_damping: float = setting(0.05, "damping factor μ at a singularity", range=(1e-4, 1.0))
    # s: by its stamp; two frame periods
    max_twist_age: float = setting(
        2.0 / 30.0, "a twist answering an older frame is not executed (LATE)", unit="s", range=(0.001, 10.0)
    )
    # the bound holds where the command acts: a command sent this close to it may arrive after it, so it may only
    # brake (no joint faster than the last output, none reversed)
    transport_allowance: float = setting(
        0.010,
        "time a command may take to leave the driver; within it of max_twist_age the held twist only brakes",
        unit="s",
        range=(0.0, 1.0),
    )
    # lockstep: /clock may lag a frame
    future_stamp_tolerance: float = setting(
        0.05,
        "how far a stamp may lie ahead of the node clock before the message is rejected",
        unit="s",
        range=(0.0, 10.0),
    )
    # the arm's tool reaches about 1 m/s
    max_linear_speed: float = setting(
        2.0, "twists faster than this are rejected as implausible", unit="m/s", range=(0.01, 100.0)
    )
    max_angular_speed: float = setting(
        6.0, "twists turning faster (wz) are rejected as implausible", unit="rad/s", range=(0.01, 100.0)
    )
    # the braking rule's room
    backend_watchdog: float = setting(
        0.05, "the backend holds the last command on its own this long when commands stop", unit="s", range=(0.0, 1.0)
    )
    # actuation_delay and jacobian_lookahead are its priors
    measure_delay: bool = setting(True, "estimate the command -> effect delay online")
    q_min: np.ndarray = field(default_factory=lambda: Q_MIN.copy())
    q_max: np.ndarray = field(default_factory=lambda: Q_MAX.copy())
    qd_max: np.ndarray = field(default_factory=lambda: QD_MAX.copy())
    qdd_max: np.ndarray = field(default_factory=lambda: QDD_MAX.copy())

    @property
    def control_period(self) -> float:
        """s between control steps, 1 / control_rate."""
        return 1.0 / self.control_rate

    def __post_init__(self):
        for name in (
            "control_rate",
            "command_timeout",
            "joint_state_timeout",
            "limit_braking_fraction",
            "singular_threshold",
            "max_damping",
            "max_twist_age",
            "max_linear_speed",
            "max_angular_speed",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"DriverConfig.{name} must be finite and > 0, got {value}")
        for name in (
            "joint_limit_margin",
            "actuation_delay",
            "jacobian_lookahead",
            "future_stamp_tolerance",
            "backend_watchdog",
            "transport_allowance",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"DriverConfig.{name} must be finite and >= 0, got {value}")
        if self.limit_braking_fraction > 1.0:
            raise InvalidInputError(
                f"DriverConfig.limit_braking_fraction must be <= 1, got {self.limit_braking_fraction}"
            )
        for name in ("q_min", "q_max", "qd_max", "qdd_max"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (4,) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"DriverConfig.{name} must be 4 finite values, got {arr}")
            object.__setattr__(self, name, arr)
        if np.any(self.qd_max <= 0) or np.any(self.qdd_max <= 0):
            raise InvalidInputError("DriverConfig.qd_max and qdd_max must be > 0")
        if np.any(self.q_max - self.q_min <= 2 * self.joint_limit_margin):
            raise InvalidInputError("DriverConfig: every joint range must be wider than 2 * joint_limit_margin")


@dataclass(frozen=True)
class DriverOutput:
    qd: np.ndarray  # joint velocity command, rad/s, ACTIVE_JOINTS order
    status: DriverStatus
    stamp_ns: int | None  # stamp of the twist this output is based on (None before the first twist)
    reason: str  # why the status is what it is ("" when OK)
    min_singular_value: float  # of the reduced Jacobian at the measured q (nan without joint state)
    damping: float  # μ used (0 away from singularities)
    limit_scale: float  # min over capped components of cap/requested (1.0: no cap active)
    twist_age: float  # s since the last accepted twist (inf: none)
    joint_state_age: float  # s since the last joint state was measured (inf: none)
    effect_delay: float = math.nan  # s, the command -> effect delay used (measured or the prior)


def _braking_speed(distance: np.ndarray, a: np.ndarray, h: float, tau: float = 0.0) -> np.ndarray:
    """Largest v >= 0 such that holding v for tau + h, then decelerating by a*h per period, stays within distance.

    The distance covered, v tau + h (v + (v - a h) + (v - 2 a h) + ...), is at most
    B(v) = v²/(2a) + v (h/2 + tau) + a h²/8; solving B(v) = distance gives
    v = a (-(h/2 + tau) + sqrt((h/2 + tau)² + 2 d'/a)), d' = distance - a h²/8. Since
    B(v - a h) = B(v) - v h - a h tau <= B(v) - v h, the cap one period later (distance - v h) is >= v - a h:
    following the caps never needs more deceleration than a. tau is the actuation delay: a command acts that long
    after it is sent, and the joint keeps its speed meanwhile.
    """
    d = distance - a * h * h / 8.0
    k = 0.5 * h + tau
    v = a * (-k + np.sqrt(k * k + 2.0 * np.maximum(d, 0.0) / a))
    return np.where(d > 0.0, v, 0.0)


def joint_limit_caps(
    q: np.ndarray, config: DriverConfig, h: float, hold: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(cap_up, cap_down) >= 0: the largest speeds towards q_max and towards q_min allowed at position q, keeping
    room for the time `hold` (default: the configured `actuation_delay`) during which the joint goes on at its
    speed before a new command acts."""
    q = np.asarray(q, dtype=float)
    a = config.limit_braking_fraction * config.qdd_max
    tau = config.actuation_delay if hold is None else float(hold)
    up = _braking_speed((config.q_max - config.joint_limit_margin) - q, a, h, tau)
    down = _braking_speed(q - (config.q_min + config.joint_limit_margin), a, h, tau)
    return np.minimum(up, config.qd_max), np.minimum(down, config.qd_max)


def apply_caps(qd: np.ndarray, cap_up: np.ndarray, cap_down: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(qd, -cap_down), cap_up)


def no_faster(qd: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """qd with every joint at most as fast as in `reference` and in its direction (0 where it would reverse):
    a command that can only brake the motion `reference` describes."""
    qd, reference = np.asarray(qd, dtype=float), np.asarray(reference, dtype=float)
    return np.where(qd * reference > 0.0, np.sign(reference) * np.minimum(np.abs(qd), np.abs(reference)), 0.0)


def rate_limit(qd_prev: np.ndarray, target: np.ndarray, qdd_max: np.ndarray, h: float) -> np.ndarray:
    """Move from qd_prev towards target by at most qdd_max*h per joint, scaling the change as a whole."""
    delta = np.asarray(target, dtype=float) - qd_prev
    ratio = np.max(np.abs(delta) / (qdd_max * h))
    if ratio <= 1.0:
        return np.array(target, dtype=float)
    return qd_prev + delta / ratio


class VelocityDriver:
    """Holds the last twist and joint state; `step(t)` returns the next command (see the module docstring)."""

    def __init__(self, config: DriverConfig | None = None, arm: ArmModel | None = None, frame_prefix: str = ""):
        # its arm's camera frame (several arms: with the arm's prefix, arm_rear/hand_camera_optical), or ''
        self.accepted_frames = (frame_prefix + CAMERA_FRAME, "")
        self.config = config or DriverConfig()
        cfg = self.config
        self.arm = arm or ArmModel()
        self.qd = np.zeros(4)  # last output
        self._qd_before = np.zeros(4)  # the output before it
        self._t_out: float | None = None
        self._q: np.ndarray | None = None
        self._qd_measured: np.ndarray | None = None  # the joint velocities of the last joint state, if it had any
        self._t_js = -math.inf  # when the last joint state was measured
        self._twist: np.ndarray | None = None  # (vx, vy, vz, wz) of the last accepted twist, None if rejected
        self._t_twist = -math.inf
        self._twist_stamp = -math.inf  # s, the frame the accepted twist answers
        self._no_twist_reason = "no twist received yet"
        self._late = False  # the twist is missing because it came too late (LATE) rather than not at all
        self.stamp_ns: int | None = None  # stamp of the last twist (accepted or rejected, never a future one)
        self.ignored_angular = False  # the last accepted twist had non-zero wx or wy (not executable)
        self.last_error = ""
        self.accepted_twists = 0
        self.rejected_twists = 0
        self.late_twists = 0  # well-formed twists not executed: they answered a frame older than max_twist_age
        self.rejected_joint_states = 0
        self.limit_overrides = 0
        self.braking_holds = 0  # outputs of a held twist near the age bound, restricted to braking
        self.non_finite_outputs = 0  # outputs the kinematics made non-finite (replaced by a deceleration)
        self.lost = 0  # times the twists stopped coming (the watchdog tripped)
        self._was_fresh = False
        self.delay = DelayEstimator(prior=min(max(cfg.jacobian_lookahead, 0.0), 0.25)) if cfg.measure_delay else None
        self.image_to_command: list[float] = []  # s from a twist's frame to its arrival here (recent, bounded)
        # Longest time one output step may take credit for (longer gaps: the arm was not following anyway).
        self.max_step_time = max(2.0 * cfg.control_period, cfg.command_timeout)

    # ------------------------------------------------------------------------------------------- inputs
    def _check_stamp(self, what: str, t: float, stamp: float) -> None:
        if not math.isfinite(stamp):
            raise InvalidInputError(f"{what} has a non-finite stamp {stamp}")
        if stamp > t + self.config.future_stamp_tolerance:
            raise InvalidInputError(
                f"{what} stamped {stamp:.3f} s lies in the future (clock {t:.3f} s, "
                f"tolerance {self.config.future_stamp_tolerance:.3f} s)"
            )

    def set_joint_state(self, t: float, q, stamp: float | None = None, qd=None) -> None:
        """Measured active joint positions (ACTIVE_JOINTS order; with their velocities `qd`, the delay estimate)
        received at time t, measured at `stamp` (s; default t). Raises InvalidInputError (nothing is kept)."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        stamp = float(t) if stamp is None else float(stamp)
        try:
            if arr.shape != (4,) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(
                    f"joint state needs 4 finite positions {list(ACTIVE_JOINTS)}, got {arr.tolist()}"
                )
            self._check_stamp("joint state", float(t), stamp)
            vel = None if qd is None else np.asarray(qd, dtype=float).reshape(-1)
            if vel is not None and (vel.shape != (4,) or not np.all(np.isfinite(vel))):
                raise InvalidInputError(f"joint state velocities must be 4 finite values, got {vel.tolist()}")
        except InvalidInputError:
            self.rejected_joint_states += 1
            raise
        if stamp < self._t_js:
            return  # an older measurement than the one held (reordered delivery): nothing new
        self._q, self._qd_measured = arr, vel
        self._t_js = stamp
        if vel is not None and self.delay is not None:
            self.delay.measure(stamp, vel)

    def set_twist(self, t: float, twist, frame_id: str = CAMERA_FRAME, stamp_ns: int | None = None) -> None:
        """Twist (vx, vy, vz, wx, wy, wz) in the camera frame received at time t, stamped stamp_ns (the frame it
        answers; None: received now).

        Raises InvalidInputError for a twist with non-finite values, a wrong size, a frame other than
        hand_camera_optical (or empty, meaning the camera frame), a speed beyond the plausibility bounds or a
        stamp in the future: counted, the stamp taken unless it lies in the future (the output answering the
        twist carries it: the lockstep acknowledgement), and the command drops to zero (STALE). StaleInputError (a
        subclass) for one answering a frame older than `max_twist_age`: counted and dropped; it changes nothing
        else (a fresher twist held goes on; without one the driver is LATE).
        """
        cfg = self.config
        t = float(t)
        stamp = t if stamp_ns is None else int(stamp_ns) * 1e-9
        try:
            self._check_stamp("twist", t, stamp)
        except InvalidInputError as exc:
            self._reject(exc)
            raise
        age = t - stamp
        if age > cfg.max_twist_age:  # as in stale_reason
            self.late_twists += 1
            self.last_error = (
                f"twist late: it answers a frame {age * 1e3:.0f} ms old "
                f"(bound {cfg.max_twist_age * 1e3:.0f} ms); not executed"
            )
            if self._twist is None or t - self._twist_stamp > cfg.max_twist_age:
                self._twist, self._late = None, True
                self._no_twist_reason = self.last_error
            raise StaleInputError(self.last_error)
        if stamp_ns is not None:
            self.stamp_ns = int(stamp_ns)
        try:
            if frame_id not in self.accepted_frames:
                raise InvalidInputError(
                    f"twist in frame {frame_id!r}: the driver takes twists in {self.accepted_frames[0]!r} "
                    "(or '' for it)"
                )
            v = np.asarray(twist, dtype=float).reshape(-1)
            if v.size != 6:
                raise InvalidInputError(f"a twist needs 6 values (vx, vy, vz, wx, wy, wz), got {v.size}")
            if not np.all(np.isfinite(v)):
                raise InvalidInputError(f"twist has non-finite values: {v.tolist()}")
            speed, turn = math.hypot(*v[:3]), float(abs(v[5]))  # hypot: no overflow for huge components
            if speed > cfg.max_linear_speed or turn > cfg.max_angular_speed:
                raise InvalidInputError(
                    f"implausible twist: |v| = {speed:.4g} m/s, |wz| = {turn:.4g} rad/s (bounds "
                    f"{cfg.max_linear_speed:g} m/s, {cfg.max_angular_speed:g} rad/s)"
                )
        except InvalidInputError as exc:
            self._reject(exc)
            raise
        self.accepted_twists += 1
        self.ignored_angular = bool(abs(v[3]) > _ZERO_TOL or abs(v[4]) > _ZERO_TOL)
        self._twist = v[[0, 1, 2, 5]]
        self._t_twist, self._twist_stamp, self._late = t, stamp, False
        self.image_to_command.append(age)
        if len(self.image_to_command) > 600:
            del self.image_to_command[:300]

    def _reject(self, exc: Exception) -> None:
        self.rejected_twists += 1
        self._twist, self._late = None, False
        self.last_error = str(exc)
        self._no_twist_reason = f"last twist rejected: {exc}"

    def stop(self) -> None:
        """Forget the command: the next steps decelerate to zero (STALE)."""
        self._twist, self._late = None, False
        self._no_twist_reason = "stopped"

    # ------------------------------------------------------------------------------------------- output
    def effect_delay(self) -> tuple[float, float]:
        """(typical, conservative) command -> effect delay, s: measured, or the configured priors."""
        cfg = self.config
        if self.delay is None or not self.delay.measured:
            return cfg.jacobian_lookahead, cfg.actuation_delay
        return self.delay.value, self.delay.upper

    def stale_reason(self, t: float) -> str:
        """Why the command is not fresh at time t ("" when it is): the watchdog of step 1."""
        cfg = self.config
        if self._q is None:
            return "no joint state received yet"
        js_age = t - self._t_js
        if js_age > cfg.joint_state_timeout:
            return f"joint states stale (measured {js_age:.3f} s ago > {cfg.joint_state_timeout:.3f} s)"
        if self._twist is None:
            return self._no_twist_reason
        twist_age = t - self._t_twist
        if twist_age > cfg.command_timeout:
            return f"twist stale: none for {twist_age:.3f} s > {cfg.command_timeout:.3f} s"
        # the bound holds when a command is sent (the simulator judges it so); within transport_allowance of it
        # the held twist only brakes (step 6)
        frame_age = t - self._twist_stamp
        if frame_age > cfg.max_twist_age:
            return f"twist late: its frame is {frame_age * 1e3:.0f} ms old (bound {cfg.max_twist_age * 1e3:.0f} ms)"
        return ""

    def step(self, t: float) -> DriverOutput:
        cfg = self.config
        t = float(t)
        period = cfg.control_period
        h = period if self._t_out is None else min(max(t - self._t_out, period), self.max_step_time)
        twist_age = t - self._t_twist
        js_age = t - self._t_js
        smin, mu, limit_scale = math.nan, 0.0, 1.0
        effect, effect_upper = self.effect_delay()

        if self._q is None:
            return self._emit(
                t,
                np.zeros(4),
                DriverStatus.HALTED,
                "no joint state received yet",
                smin,
                mu,
                limit_scale,
                twist_age,
                js_age,
                effect,
            )

        reason = self.stale_reason(t)
        fresh = not reason
        if self._was_fresh and not fresh and "stale" in reason:
            self.lost += 1
        self._was_fresh = fresh

        # Where the joints are now: they went on at their measured velocity (else: the last command) since they
        # were measured; the new command acts `effect` later still.
        moving = self.qd if self._qd_measured is None else self._qd_measured
        q = self._q + moving * max(js_age, 0.0)
        try:
            J = self.arm.reduced_camera_jacobian(q + self.qd * effect, reference="camera")
            if reason:
                target = np.zeros(4)
                smin = float(np.linalg.svd(J, compute_uv=False).min())
            else:  # (its own SVD gives σ_min)
                res = twist_to_joint_velocities(J, self._twist, cfg.qd_max, cfg.singular_threshold, cfg.max_damping)
                target, mu, smin = res.qd, res.damping, res.min_singular_value
        except ValueError as exc:  # non-finite Jacobian and the like: stop, say why
            self.last_error = f"kinematics failed: {exc}"
            return self._emit(
                t,
                rate_limit(self.qd, np.zeros(4), cfg.qdd_max, h),
                DriverStatus.HALTED,
                self.last_error,
                smin,
                mu,
                limit_scale,
                twist_age,
                js_age,
                effect,
            )
        if not np.all(np.isfinite(target)):  # an overflow in the kinematics must never reach the arm or the state
            self.non_finite_outputs += 1
            self.last_error = f"kinematics gave non-finite joint velocities {target.tolist()}: decelerating"
            return self._emit(
                t,
                rate_limit(self.qd, np.zeros(4), cfg.qdd_max, h),
                DriverStatus.HALTED,
                self.last_error,
                smin,
                mu,
                limit_scale,
                twist_age,
                js_age,
                effect,
            )

        # the joint keeps its speed until a command acts, and the backend may hold it for its watchdog's time
        hold = effect_upper + max(0.0, cfg.backend_watchdog - h)
        cap_up, cap_down = joint_limit_caps(q, cfg, h, hold)
        capped = apply_caps(target, cap_up, cap_down)
        reduced = np.abs(capped) < np.abs(target) - _ZERO_TOL
        if np.any(reduced):
            limit_scale = float(np.min(np.abs(capped[reduced]) / np.abs(target[reduced])))
        out = rate_limit(self.qd, capped, cfg.qdd_max, h)
        clamped = apply_caps(out, cap_up, cap_down)
        if np.any(np.abs(clamped - out) > _ZERO_TOL):
            self.limit_overrides += 1
        out = clamped
        # A held twist whose frame nears the bound (it may reach the arm after it): it only brakes, so a command
        # acting on information older than the bound never speeds a joint up (the simulator's stale check).
        if not reason and (t - self._twist_stamp) + cfg.transport_allowance > cfg.max_twist_age:
            braked = no_faster(out, self.qd)
            if np.any(np.abs(braked - out) > _ZERO_TOL):
                self.braking_holds += 1
            out = braked

        if reason:
            status = DriverStatus.LATE if reason.startswith("twist late") else DriverStatus.STALE
        elif np.any(reduced) and np.all(np.abs(capped) <= _ZERO_TOL):
            joints = [ACTIVE_JOINTS[i] for i in np.flatnonzero(reduced)]
            # The command is zero after the caps; the output reaches zero within the acceleration bound.
            status, reason = DriverStatus.HALTED, f"command pushes {', '.join(joints)} into its limit"
        elif np.any(reduced):
            joints = [ACTIVE_JOINTS[i] for i in np.flatnonzero(reduced)]
            status, reason = DriverStatus.DECELERATING_LIMIT, f"near the limit of {', '.join(joints)}"
        elif mu > 0.0:
            status, reason = DriverStatus.DECELERATING_SINGULARITY, f"near a singularity (σ_min = {smin:.4f})"
        else:
            status = DriverStatus.OK
        return self._emit(t, out, status, reason, smin, mu, limit_scale, twist_age, js_age, effect)

    def at_sending(self, t: float) -> np.ndarray:
        """The last output as it may be sent at time t (the caller's clock, just before the publish): when its
        twist's frame has meanwhile come within `transport_allowance` of the bound (the step itself was held up,
        e.g. the process preempted), it may only brake against the output before it (step 6 again)."""
        cfg = self.config
        if (t - self._twist_stamp) + cfg.transport_allowance > cfg.max_twist_age:
            braked = no_faster(self.qd, self._qd_before)
            if np.any(np.abs(braked - self.qd) > _ZERO_TOL):
                self.braking_holds += 1
                self.qd = braked
        return self.qd.copy()

    def _emit(self, t, qd, status, reason, smin, mu, limit_scale, twist_age, js_age, effect) -> DriverOutput:
        self._qd_before = self.qd
        self.qd = np.asarray(qd, dtype=float)
        self._t_out = t
        if self.delay is not None:
            self.delay.command(t, self.qd)
        return DriverOutput(
            self.qd.copy(), status, self.stamp_ns, reason, smin, mu, limit_scale, twist_age, js_age, effect
        )
