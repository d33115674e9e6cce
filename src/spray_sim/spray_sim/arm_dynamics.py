"""Joint-level dynamics of the simulated arm: what the motor drivers do with a joint velocity command.

Per joint: the commanded velocity is clipped to +-QD_MAX, followed through a first-order motor lag (time
constant `motor_time_constant`, exact exponential discretisation), with the acceleration clipped to +-QDD_MAX;
positions stop hard at the joint limits (position clamped, velocity zeroed). Commands wait in a time-ordered queue
until their effective time (the latency model), and the arm stops (command -> 0) when no command took effect for
`command_timeout`, as real drivers do (50 ms: a dead or stalled controller must not keep the arm going). The
published positions carry Gaussian encoder noise. Time is integer nanoseconds. No ROS.

What the arm saw is kept for the audit (tests, the benchmark): each watchdog stop and each return to rest as (kind,
time) in `events`, and the commands that acted on stale information: a command stamped with the frame it answers
that was sent (realtime: its DDS source timestamp; else: takes effect) more than `stale_after` after that stamp and
does not merely brake (some joint speeds up or reverses against both the last command received and its own motion)
is a stale command. The arm's controller refuses it and brakes instead (`refuse_stale_commands`, counted in
`stale_refused`: the one check a sender stalled between its own age check and the write cannot escape); with the
refusal off it acts and is counted in `stale_commands` (executed). Braking commands (a driver's deceleration to zero
after its inputs stopped) carry an old stamp by nature and are no stale control. A realtime command is judged by
when it was sent: the time it then takes to reach the physics is the simulator's own (its process starved on a
loaded machine, which a real arm's controller is not: measured apart, the simulator's command_receive_delay
figures); it still acts when it arrives.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, replace

import numpy as np

from spray_core.arm_model import Q_MAX, Q_MIN, QD_MAX, QDD_MAX
from spray_core.config import setting
from spray_core.errors import InvalidInputError


@dataclass(frozen=True)
class ArmDynamicsConfig:
    """The simulated arm's settings (the simulator's parameters; the limits and velocity noise are not)."""

    motor_time_constant: float = setting(0.03, "first-order motor lag", unit="s", range=(0.0, 1.0))
    command_timeout: float = setting(
        0.05, "sim time without a new command taking effect -> the arm stops", unit="s", range=(0.001, 10.0)
    )
    encoder_noise: float = setting(
        0.0005, "std of the published joint positions (0: off)", unit="rad", range=(0.0, 0.1)
    )
    refuse_stale_commands: bool = setting(
        True,
        "the arm's controller refuses a command sent later than stale_command_age after the frame it answers "
        "(unless it only brakes) and brakes instead",
    )
    velocity_noise: float = 0.0  # rad/s, std of the published velocities
    qd_max: tuple = tuple(QD_MAX)
    qdd_max: tuple = tuple(QDD_MAX)
    q_min: tuple = tuple(Q_MIN)
    q_max: tuple = tuple(Q_MAX)

    def __post_init__(self):
        if not self.motor_time_constant >= 0.0 or not self.command_timeout > 0.0:
            raise InvalidInputError(
                f"need motor_time_constant >= 0 and command_timeout > 0, got "
                f"{self.motor_time_constant}, {self.command_timeout}"
            )
        if not (self.encoder_noise >= 0.0 and self.velocity_noise >= 0.0):
            raise InvalidInputError("noise levels must be >= 0")


REST_SPEED = 0.01  # rad/s: every joint slower than this is at rest (the motor lag makes the approach exponential)


class CommandQueue:
    """Velocity commands ordered by effective time (ns); ties keep the arrival order. Each may carry the stamp
    (ns) of the frame it answers (None: it answers none)."""

    def __init__(self):
        self._heap: list = []
        self._seq = 0

    def push(self, t_effective_ns: int, velocity, stamp_ns: int | None = None, sent_ns: int | None = None) -> None:
        v = np.asarray(velocity, float)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise InvalidInputError(f"joint velocity command must be 4 finite values, got {velocity!r}")
        heapq.heappush(self._heap, (int(t_effective_ns), self._seq, v.copy(), stamp_ns, sent_ns))
        self._seq += 1

    def pop_due(self, t_ns: int) -> list[tuple[int, np.ndarray, int | None, int | None]]:
        """All commands with effective time <= t_ns, in time order: (effective time, velocity, stamp, sent)."""
        out = []
        while self._heap and self._heap[0][0] <= t_ns:
            t, _, v, stamp, sent = heapq.heappop(self._heap)
            out.append((t, v, stamp, sent))
        return out

    def clear(self) -> None:
        self._heap.clear()

    def next_time(self) -> int | None:
        """Effective time of the earliest queued command, None when empty."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)


class ArmDynamics:
    def __init__(self, q0, config: ArmDynamicsConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config or ArmDynamicsConfig()
        c = self.config
        self.qd_max = np.asarray(c.qd_max, float)
        self.qdd_max = np.asarray(c.qdd_max, float)
        self.q_min = np.asarray(c.q_min, float)
        self.q_max = np.asarray(c.q_max, float)
        q0 = np.asarray(q0, float)
        if q0.shape != (4,) or not np.all(np.isfinite(q0)):
            raise InvalidInputError(f"initial joints must be 4 finite values, got {q0!r}")
        self.q = np.clip(q0, self.q_min, self.q_max)
        self.qd = np.zeros(4)
        self.command = np.zeros(4)  # the command in effect (before clipping)
        self.last_received = np.zeros(4)  # the last command that took effect (the watchdog's zero is none)
        self.t_ns = 0
        self.last_command_ns: int | None = None  # effective time of the command in effect
        self.queue = CommandQueue()
        self.rng = rng or np.random.default_rng(0)
        self.timeouts = 0  # times the watchdog stopped the arm
        self.limit_hits = 0  # integration steps that ended on a hard stop while pushing into it
        self.stale_after_ns: int | None = None  # see the module docstring; None: not checked
        self.stale_commands = 0  # stale commands executed (refuse_stale_commands off)
        self.stale_refused = 0  # stale commands the controller refused (refuse_stale_commands on)
        self.stale_ages: list[float] = []  # s from frame to judgement of the stale commands (the first 100)
        self.halts = 0  # forced stops (halt)
        self.events: list[tuple[str, int]] = []  # ("watchdog" | "halt" | "rest", t_ns), bounded
        self._timed_out = True
        self._moving = False

    def push_command(
        self, t_effective_ns: int, velocity, stamp_ns: int | None = None, sent_ns: int | None = None
    ) -> None:
        """Queue a command acting at t_effective_ns, answering the frame stamped stamp_ns, sent by the controller
        at sent_ns (None: judged at its effect; see the module docstring)."""
        self.queue.push(t_effective_ns, velocity, stamp_ns, sent_ns)

    def halt(self, t_ns: int) -> None:
        """Stop now: drop every queued command, command zero from t_ns (the controller is gone)."""
        self.queue.clear()
        self.queue.push(max(int(t_ns), self.t_ns), np.zeros(4))
        self.halts += 1
        self._event("halt", max(int(t_ns), self.t_ns))

    def _event(self, kind: str, t_ns: int) -> None:
        self.events.append((kind, int(t_ns)))
        if len(self.events) > 10000:
            del self.events[:5000]

    def _is_braking(self, v: np.ndarray) -> bool:
        """Every joint keeps its direction and slows down (or holds) against the last command received (after a
        watchdog stop: the one before it, which a decelerating controller goes on from) or against its own motion
        (a command below the speed the joint still coasts at slows it down too)."""

        def slower(ref):
            return (np.abs(v) <= np.abs(ref) + 1e-9) & (v * ref >= 0.0)

        return bool(np.all(slower(self.last_received) | slower(self.qd)))

    def _update_command(self) -> None:
        for t, v, stamp, sent in self.queue.pop_due(self.t_ns):
            judged = t if sent is None else sent
            if (
                self.stale_after_ns is not None
                and stamp is not None
                and judged - stamp > self.stale_after_ns
                and not self._is_braking(v)
            ):
                if len(self.stale_ages) < 100:
                    self.stale_ages.append((judged - stamp) * 1e-9)
                if self.config.refuse_stale_commands:
                    # the sender was late (stalled between its own age check and the write): brake, not act
                    self.stale_refused += 1
                    self.command = np.zeros(4)
                    continue
                self.stale_commands += 1
            self.command = self.last_received = v
            self.last_command_ns = t
            self._timed_out = False
        timeout_ns = self.config.command_timeout * 1e9
        stale = self.last_command_ns is None or (self.t_ns - self.last_command_ns) > timeout_ns
        if stale and not self._timed_out:
            self.timeouts += 1
            self._timed_out = True
            self._event("watchdog", self.t_ns)
        if stale:
            self.command = np.zeros(4)

    def step(self, dt_ns: int) -> None:
        """Advance by dt_ns: the command in effect at the start of the step holds over it."""
        if dt_ns <= 0:
            return
        self._update_command()
        dt = dt_ns * 1e-9
        # np.minimum/np.maximum: np.clip costs ~5x more on 4-vectors, and this runs at 1 kHz
        target = np.minimum(np.maximum(self.command, -self.qd_max), self.qd_max)
        tau = self.config.motor_time_constant
        alpha = 1.0 if tau <= 0.0 else 1.0 - np.exp(-dt / tau)
        step = self.qdd_max * dt
        dqd = np.minimum(np.maximum((target - self.qd) * alpha, -step), step)
        qd_new = np.minimum(np.maximum(self.qd + dqd, -self.qd_max), self.qd_max)
        q_new = self.q + 0.5 * (self.qd + qd_new) * dt
        stop = (q_new < self.q_min) | (q_new > self.q_max)  # hit a hard stop during this step
        if stop.any():
            self.limit_hits += int(np.count_nonzero(stop))
            q_new = np.minimum(np.maximum(q_new, self.q_min), self.q_max)
            qd_new = np.where(stop, 0.0, qd_new)
        self.q, self.qd = q_new, qd_new
        self.t_ns += int(dt_ns)
        moving = bool(np.any(np.abs(qd_new) >= REST_SPEED))
        if self._moving and not moving:
            self._event("rest", self.t_ns)
        self._moving = moving

    def advance_to(self, t_ns: int, max_step_ns: int = 1_000_000) -> None:
        """Integrate to t_ns in steps of at most max_step_ns, split at the queued commands' effective times
        so that each command acts exactly when it is due (not at the next step boundary)."""
        while self.t_ns < t_ns:
            step = min(max_step_ns, t_ns - self.t_ns)
            due = self.queue.next_time()
            if due is not None and self.t_ns < due < self.t_ns + step:
                step = due - self.t_ns
            self.step(step)

    def predicted(self, t_ns: int, max_step_ns: int = 1_000_000) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) the arm will have at t_ns with the commands queued now: integrated on a copy (this arm, its
        queue, counters and encoder noise untouched)."""
        twin = ArmDynamics.__new__(ArmDynamics)
        twin.__dict__.update(self.__dict__)
        twin.queue = CommandQueue()
        twin.queue._heap, twin.queue._seq = list(self.queue._heap), self.queue._seq
        twin.events = []
        twin.advance_to(int(t_ns), max_step_ns)
        return twin.q.copy(), twin.qd.copy()

    def braking_time(self, qd=None, max_s: float = 5.0) -> float:
        """Seconds this arm needs from velocity `qd` (default: its own) to rest (every joint below REST_SPEED)
        when commanded zero: its deceleration limit and motor lag, integrated on a copy (1 ms steps)."""
        qd = self.qd if qd is None else np.asarray(qd, float)
        mid = 0.5 * (self.q_min + self.q_max)
        arm = ArmDynamics(mid, replace(self.config, encoder_noise=0.0, command_timeout=max_s + 1.0))
        arm.qd = qd.copy()
        arm.push_command(0, np.zeros(4))
        while np.any(np.abs(arm.qd) >= REST_SPEED) and arm.t_ns < max_s * 1e9:
            arm.step(1_000_000)
        return arm.t_ns * 1e-9

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) as the encoders report them (with noise)."""
        c = self.config
        q = self.q + (self.rng.normal(0.0, c.encoder_noise, 4) if c.encoder_noise > 0 else 0.0)
        qd = self.qd + (self.rng.normal(0.0, c.velocity_noise, 4) if c.velocity_noise > 0 else 0.0)
        return q, qd
