"""The arm driver's core (no rclpy): camera twist -> safe joint velocity commands, one control step at a time.

Pipeline of `VelocityDriver.step(t)` (t = the caller's clock in seconds: the node clock, i.e. sim time in lockstep):

1. Watchdog. The command is *fresh* while the last accepted twist was received less than `command_timeout` ago
   and the last joint state less than `joint_state_timeout` ago. Otherwise (no twist yet, a stale twist, a
   rejected twist, stale joint states) the target is zero and the status STALE. Before any joint state arrived
   the output is zero and the status HALTED (nothing is known about the arm).
2. Kinematics (`kinematics.twist_to_joint_velocities`): (vx, vy, vz, wz) of the twist in `hand_camera_optical`
   through the reduced 4x4 camera Jacobian (`ArmModel.reduced_camera_jacobian`, camera reference), taken at the
   joints predicted `jacobian_lookahead` ahead at the last output (where the arm will be when the command acts:
   on this rotating arm a straight-line twist needs ever-changing joint speeds, and the Jacobian of the measured
   joints would leave the camera lagging sideways by about J·q̈·delay), with damped least
   squares below `singular_threshold`, then the whole vector scaled to QD_MAX (the tool keeps its direction).
   wx and wy cannot be executed (the tool stays level): they are ignored and flagged (`ignored_angular`).
3. Joint-limit caps (`joint_limit_caps`), per joint and only on the velocity *towards* a limit: a braking-distance
   rule for the discrete controller. Joint i may move towards its limit at most at the speed v from which
   decelerating by `braking_fraction * QDD_MAX[i] * h` per control period stops it at `limit_margin` inside the
   limit (holding v for the current period included). The velocity away from a limit is untouched; a joint at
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

Guarantee (unit-tested): integrating the outputs over the control period never takes a joint past
`limit - limit_margin`, and consecutive outputs never differ by more than QDD_MAX * h, except through the
safety clamp. After a command stops, the output reaches zero within max_i |qd_i| / QDD_MAX[i] plus one
period of the watchdog tripping.

Times are the receipt times given by the caller (not the message stamps): the stamp of a twist is the image it
answers, which is older than its arrival by the perception and planning latency.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from spray_core.arm_model import ACTIVE_JOINTS, CAMERA_FRAME, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, ArmModel
from spray_core.errors import InvalidInputError

from .kinematics import twist_to_joint_velocities

# A twist with an empty frame_id is taken as given in the camera frame (planners that leave the header empty).
ACCEPTED_FRAMES = (CAMERA_FRAME, "")
_ZERO_TOL = 1e-12


class DriverStatus(enum.Enum):
    """What the driver is doing; the node publishes the name as the status message."""

    OK = "OK"
    DECELERATING_LIMIT = "DECELERATING_LIMIT"  # a joint-limit cap reduces the command
    DECELERATING_SINGULARITY = "DECELERATING_SINGULARITY"  # damped least squares is damping
    HALTED = "HALTED"  # zero command: pushing into a limit, no joint state, or an error (output decays to 0)
    STALE = "STALE"  # watchdog: no fresh (accepted) twist or no fresh joint state; decelerating to zero


@dataclass(frozen=True)
class DriverConfig:
    control_period: float = 0.01  # s (100 Hz)
    command_timeout: float = 0.05  # s without an accepted twist -> STALE
    joint_state_timeout: float = 0.05  # s without a joint state -> STALE
    limit_margin: float = 0.02  # rad: the command stops joints this far inside their limits
    braking_fraction: float = 0.5  # share of QDD_MAX the limit braking rule plans with (0, 1]
    # s from a command to its effect on the joint (the frame + 10 ms the simulator models, plus the motor's lag):
    # the joint keeps its speed that long, so the braking rule measures the distance left from where it will be.
    actuation_delay: float = 0.075
    # s ahead of the measured joints at which the Jacobian is taken: the command acts that much later, when the
    # arm has moved on (at the last output), and on a rotating arm the same twist needs other joint speeds there
    # (0: at the measured joints)
    jacobian_lookahead: float = 0.075
    singular_threshold: float = 0.02  # σ_min of the reduced Jacobian below which damping starts
    max_damping: float = 0.05  # μ at σ_min = 0
    q_min: np.ndarray = field(default_factory=lambda: Q_MIN.copy())
    q_max: np.ndarray = field(default_factory=lambda: Q_MAX.copy())
    qd_max: np.ndarray = field(default_factory=lambda: QD_MAX.copy())
    qdd_max: np.ndarray = field(default_factory=lambda: QDD_MAX.copy())

    def __post_init__(self):
        for name in ("control_period", "command_timeout", "joint_state_timeout", "braking_fraction",
                     "singular_threshold", "max_damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"DriverConfig.{name} must be finite and > 0, got {value}")
        for name in ("limit_margin", "actuation_delay", "jacobian_lookahead"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInputError(f"DriverConfig.{name} must be finite and >= 0, got {value}")
        if self.braking_fraction > 1.0:
            raise InvalidInputError(f"DriverConfig.braking_fraction must be <= 1, got {self.braking_fraction}")
        for name in ("q_min", "q_max", "qd_max", "qdd_max"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (4,) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"DriverConfig.{name} must be 4 finite values, got {arr}")
            object.__setattr__(self, name, arr)
        if np.any(self.qd_max <= 0) or np.any(self.qdd_max <= 0):
            raise InvalidInputError("DriverConfig.qd_max and qdd_max must be > 0")
        if np.any(self.q_max - self.q_min <= 2 * self.limit_margin):
            raise InvalidInputError("DriverConfig: every joint range must be wider than 2 * limit_margin")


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
    joint_state_age: float  # s since the last joint state (inf: none)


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


def joint_limit_caps(q: np.ndarray, config: DriverConfig, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(cap_up, cap_down) >= 0: the largest speeds towards q_max and towards q_min allowed at position q, keeping
    room for the `actuation_delay` during which the joint goes on at its speed."""
    q = np.asarray(q, dtype=float)
    a = config.braking_fraction * config.qdd_max
    tau = config.actuation_delay
    up = _braking_speed((config.q_max - config.limit_margin) - q, a, h, tau)
    down = _braking_speed(q - (config.q_min + config.limit_margin), a, h, tau)
    return np.minimum(up, config.qd_max), np.minimum(down, config.qd_max)


def apply_caps(qd: np.ndarray, cap_up: np.ndarray, cap_down: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(qd, -cap_down), cap_up)


def rate_limit(qd_prev: np.ndarray, target: np.ndarray, qdd_max: np.ndarray, h: float) -> np.ndarray:
    """Move from qd_prev towards target by at most qdd_max*h per joint, scaling the change as a whole."""
    delta = np.asarray(target, dtype=float) - qd_prev
    ratio = np.max(np.abs(delta) / (qdd_max * h))
    if ratio <= 1.0:
        return np.array(target, dtype=float)
    return qd_prev + delta / ratio


class VelocityDriver:
    """Holds the last twist and joint state; `step(t)` returns the next command (see the module docstring)."""

    def __init__(self, config: DriverConfig | None = None, arm: ArmModel | None = None):
        self.config = config or DriverConfig()
        self.arm = arm or ArmModel()
        self.qd = np.zeros(4)  # last output
        self._t_out: float | None = None
        self._q: np.ndarray | None = None
        self._t_js = -math.inf
        self._twist: np.ndarray | None = None  # (vx, vy, vz, wz) of the last accepted twist, None if rejected
        self._t_twist = -math.inf
        self._no_twist_reason = "no twist received yet"
        self.stamp_ns: int | None = None  # stamp of the last twist (accepted or rejected)
        self.ignored_angular = False  # the last accepted twist had non-zero wx or wy (not executable)
        self.last_error = ""
        self.accepted_twists = 0
        self.rejected_twists = 0
        self.rejected_joint_states = 0
        self.limit_overrides = 0
        # Longest time one output step may take credit for (longer gaps: the arm was not following anyway).
        self.max_step_time = max(2.0 * self.config.control_period, self.config.command_timeout)

    # ------------------------------------------------------------------------------------------- inputs
    def set_joint_state(self, t: float, q) -> None:
        """Measured active joint positions (ACTIVE_JOINTS order) received at time t. Raises InvalidInputError."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        if arr.shape != (4,) or not np.all(np.isfinite(arr)):
            self.rejected_joint_states += 1
            raise InvalidInputError(f"joint state needs 4 finite positions {list(ACTIVE_JOINTS)}, got {arr.tolist()}")
        self._q = arr
        self._t_js = float(t)

    def set_twist(self, t: float, twist, frame_id: str = CAMERA_FRAME, stamp_ns: int | None = None) -> None:
        """Twist (vx, vy, vz, wx, wy, wz) in the camera frame received at time t, stamped stamp_ns.

        A twist with non-finite values, a wrong size or a frame other than hand_camera_optical (or empty,
        meaning the camera frame) raises InvalidInputError; it is counted, its stamp is still taken (the output
        answering it carries it) and the command drops to zero as for a stale twist.
        """
        if stamp_ns is not None:
            self.stamp_ns = int(stamp_ns)
        try:
            if frame_id not in ACCEPTED_FRAMES:
                raise InvalidInputError(
                    f"twist in frame {frame_id!r}: the driver takes twists in {CAMERA_FRAME!r} (or '' for it)")
            v = np.asarray(twist, dtype=float).reshape(-1)
            if v.size != 6:
                raise InvalidInputError(f"a twist needs 6 values (vx, vy, vz, wx, wy, wz), got {v.size}")
            if not np.all(np.isfinite(v)):
                raise InvalidInputError(f"twist has non-finite values: {v.tolist()}")
        except InvalidInputError as exc:
            self.rejected_twists += 1
            self._twist = None
            self.last_error = str(exc)
            self._no_twist_reason = f"last twist rejected: {exc}"
            raise
        self.accepted_twists += 1
        self.ignored_angular = bool(abs(v[3]) > _ZERO_TOL or abs(v[4]) > _ZERO_TOL)
        self._twist = v[[0, 1, 2, 5]]
        self._t_twist = float(t)

    def stop(self) -> None:
        """Forget the command: the next steps decelerate to zero (STALE)."""
        self._twist = None
        self._no_twist_reason = "stopped"

    # ------------------------------------------------------------------------------------------- output
    def stale_reason(self, t: float) -> str:
        """Why the command is not fresh at time t ("" when it is): the watchdog of step 1."""
        cfg = self.config
        if self._q is None:
            return "no joint state received yet"
        js_age = t - self._t_js
        if js_age > cfg.joint_state_timeout:
            return f"joint states stale ({js_age:.3f} s > {cfg.joint_state_timeout:.3f} s)"
        if self._twist is None:
            return self._no_twist_reason
        twist_age = t - self._t_twist
        if twist_age > cfg.command_timeout:
            return f"twist stale ({twist_age:.3f} s > {cfg.command_timeout:.3f} s)"
        return ""

    def step(self, t: float) -> DriverOutput:
        cfg = self.config
        t = float(t)
        period = cfg.control_period
        h = period if self._t_out is None else min(max(t - self._t_out, period), self.max_step_time)
        twist_age = t - self._t_twist
        js_age = t - self._t_js
        smin, mu, limit_scale = math.nan, 0.0, 1.0

        if self._q is None:
            return self._emit(t, np.zeros(4), DriverStatus.HALTED, "no joint state received yet",
                              smin, mu, limit_scale, twist_age, js_age)

        reason = self.stale_reason(t)

        q = self._q
        try:
            J = self.arm.reduced_camera_jacobian(q + self.qd * cfg.jacobian_lookahead, reference="camera")
            smin = float(np.linalg.svd(J, compute_uv=False).min())
            if reason:
                target = np.zeros(4)
            else:
                res = twist_to_joint_velocities(J, self._twist, cfg.qd_max, cfg.singular_threshold,
                                                cfg.max_damping)
                target, mu, smin = res.qd, res.damping, res.min_singular_value
        except ValueError as exc:  # non-finite Jacobian and the like: stop, say why
            self.last_error = f"kinematics failed: {exc}"
            return self._emit(t, rate_limit(self.qd, np.zeros(4), cfg.qdd_max, h), DriverStatus.HALTED,
                              self.last_error, smin, mu, limit_scale, twist_age, js_age)

        cap_up, cap_down = joint_limit_caps(q, cfg, h)
        capped = apply_caps(target, cap_up, cap_down)
        reduced = np.abs(capped) < np.abs(target) - _ZERO_TOL
        if np.any(reduced):
            limit_scale = float(np.min(np.abs(capped[reduced]) / np.abs(target[reduced])))
        out = rate_limit(self.qd, capped, cfg.qdd_max, h)
        clamped = apply_caps(out, cap_up, cap_down)
        if np.any(np.abs(clamped - out) > _ZERO_TOL):
            self.limit_overrides += 1
        out = clamped

        if reason:
            status = DriverStatus.STALE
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
        return self._emit(t, out, status, reason, smin, mu, limit_scale, twist_age, js_age)

    def _emit(self, t, qd, status, reason, smin, mu, limit_scale, twist_age, js_age) -> DriverOutput:
        self.qd = np.asarray(qd, dtype=float)
        self._t_out = t
        return DriverOutput(self.qd.copy(), status, self.stamp_ns, reason, smin, mu, limit_scale,
                            twist_age, js_age)
