"""The simulator's command timing rules without ROS: stamps and sim time, which stamps are valid, when a command
acts, and the realtime bookkeeping of how old the commands are.

* Stamps: sim time itself in lockstep; in realtime wall time, sim time 0 being the run's wall start.
* A stamp may name no time after the newest published event (lockstep), or after the wall clock's present plus
  `future_stamp_tolerance` (realtime): it would answer no frame published. Such a command (or raw ack) is rejected
  and acknowledges nothing.
* Lockstep: a joint command answering the frame stamped t acts at t + frame period + command_latency (the
  simulation's latency model); a nozzle command (std_msgs/Bool, no stamp) answers the frame being awaited and acts
  with the same latency.
* Realtime: commands act on arrival (their DDS reception time), or at once when the physics already passed it
  (counted late); a joint command is judged by when it was sent (ArmDynamics), and the first command answering a
  frame gives the end-to-end age (exposure -> arrival).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.errors import InvalidInputError

KEEP = 20000  # samples of each age list kept (the older half goes when it is full)


def joint_velocities(names: Sequence[str], velocities: Sequence[float], joints=ACTIVE_JOINTS) -> np.ndarray:
    """A joint velocity command's velocities in `joints` order; InvalidInputError (saying why) unless it names
    each joint once and every velocity is finite."""
    names, vel = list(names), list(velocities)
    if len(vel) != len(joints) or len(names) != len(joints):
        raise InvalidInputError(
            f"need {len(joints)} names and velocities {list(joints)}, got {len(names)} names and {len(vel)} velocities"
        )
    if sorted(names) != sorted(joints):
        raise InvalidInputError(f"joint names {names} are not {list(joints)}")
    v = np.array([vel[names.index(j)] for j in joints], float)
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"non-finite velocities {v.tolist()}")
    return v


def _keep(samples: list, value: float) -> None:
    samples.append(value)
    if len(samples) > KEEP:
        del samples[: KEEP // 2]


def percentile_ms(samples_s: Sequence[float], percentile: float) -> float:
    """The percentile of durations in s, in ms; NaN without samples."""
    return float(np.percentile(list(samples_s), percentile) * 1e3) if len(samples_s) else float("nan")


class CommandTiming:
    """Stamps <-> sim time and when commands act (see the module doc). `latency_model(stamp_sim_ns)`: when a
    lockstep command answering that frame acts (`Simulation.command_effective_ns`); `wall_clock`: ns (injectable)."""

    def __init__(
        self,
        lockstep: bool,
        future_stamp_tolerance: float,
        latency_model: Callable[[int], int],
        wall_clock: Callable[[], int] = time.time_ns,
    ):
        self.lockstep = bool(lockstep)
        self.future_tolerance_ns = int(round(future_stamp_tolerance * 1e9))
        self.latency_model = latency_model
        self.wall_clock = wall_clock
        self.wall_start_ns = wall_clock()  # realtime: the wall time of sim time 0 (set again when the run starts)
        self.published_ns = -1  # sim time of the newest event published: no valid stamp lies beyond it
        self.awaiting_stamp: int | None = None  # stamp of the hand frame the graph is answering (lockstep)
        self.newest_answered = -1  # realtime: the newest frame stamp a command answered
        self.command_ages: list[float] = []  # realtime: s from a frame's stamp to the first command answering it
        self.receive_delays: list[float] = []  # realtime: s from a command's DDS source timestamp to its reception

    # ------------------------------------------------------------------------------------------ time
    def stamp_ns(self, t_ns: int) -> int:
        """Message stamp of sim time t_ns."""
        return t_ns if self.lockstep else self.wall_start_ns + t_ns

    def sim_ns(self, stamp_ns: int) -> int:
        """Sim time of a stamp (or of a wall time, realtime)."""
        return stamp_ns if self.lockstep else stamp_ns - self.wall_start_ns

    def now_sim_ns(self, sim_t_ns: int) -> int:
        """The present in sim time: the simulation's own (lockstep), the wall clock's (realtime)."""
        return sim_t_ns if self.lockstep else self.wall_clock() - self.wall_start_ns

    def stamp_bound_ns(self, sim_t_ns: int) -> int:
        """Latest sim time a stamp may name: the newest published event (lockstep), the wall clock's present
        plus the tolerance (realtime)."""
        if self.lockstep:
            return self.published_ns
        return self.now_sim_ns(sim_t_ns) + self.future_tolerance_ns

    def check_command_stamp(self, stamp_ns: int, sim_t_ns: int) -> int:
        """The sim time of a command's stamp; InvalidInputError when it lies beyond `stamp_bound_ns`."""
        stamp_sim = self.sim_ns(stamp_ns)
        bound = self.stamp_bound_ns(sim_t_ns)
        if stamp_sim > bound:
            raise InvalidInputError(
                f"stamp {stamp_ns * 1e-9:.3f} s lies in the future (latest valid "
                f"{self.stamp_ns(max(bound, 0)) * 1e-9:.3f} s): it answers no frame published"
            )
        return stamp_sim

    def check_ack_stamp(self, stamp_ns: int, sim_t_ns: int) -> None:
        """InvalidInputError when a raw ack's stamp lies beyond `stamp_bound_ns`."""
        if self.sim_ns(stamp_ns) > self.stamp_bound_ns(sim_t_ns):
            raise InvalidInputError(f"stamp {stamp_ns * 1e-9:.3f} s lies in the future: it answers no frame")

    # ------------------------------------------------------------------------------------- acting
    def push(
        self, sim, velocity, stamp_ns: int, received_wall_ns: int, sent_wall_ns: int | None = None, arm: int = 0
    ) -> bool:
        """Check a joint command's stamp and queue it on `sim` (a `Simulation`) to act when the rules say;
        returns whether it acts late (after the physics' present). InvalidInputError (nothing queued) for a
        stamp beyond `stamp_bound_ns`."""
        stamp_sim = self.check_command_stamp(stamp_ns, sim.t_ns)
        if self.lockstep:
            return sim.push_command(stamp_sim, velocity, arm=arm) < sim.t_ns
        effective, sent_sim, late = self.realtime_command(stamp_ns, received_wall_ns, sent_wall_ns, sim.t_ns)
        sim.push_command(stamp_sim, velocity, effective_ns=effective, sent_ns=sent_sim, arm=arm)
        return late

    def realtime_command(
        self, stamp_ns: int, received_wall_ns: int, sent_wall_ns: int | None, sim_t_ns: int
    ) -> tuple[int, int | None, bool]:
        """(effective sim ns, sent sim ns or None, late) of an accepted realtime joint command: it acts when it
        arrives, judged by when it was sent (no later than its reception); how long the simulator took to receive
        it is its own delay, kept apart from the command's age."""
        arrival = self.sim_ns(received_wall_ns)
        late = arrival < sim_t_ns  # the physics already passed its arrival: it acts now, late
        sent_sim = None if not sent_wall_ns else self.sim_ns(min(sent_wall_ns, received_wall_ns))
        if sent_sim is not None:
            _keep(self.receive_delays, (received_wall_ns - sent_wall_ns) * 1e-9)
        if stamp_ns > self.newest_answered:  # the first command answering a frame: the end-to-end latency
            self.newest_answered = stamp_ns
            _keep(self.command_ages, (received_wall_ns - stamp_ns) * 1e-9)
        return max(arrival, sim_t_ns), sent_sim, late

    def nozzle_effective_ns(self, received_wall_ns: int | None, sim_t_ns: int) -> int:
        """When a nozzle command acts: with the awaited frame's latency (lockstep), on arrival (realtime), or on
        the valve's next update (-1: no frame awaited yet, or no reception time)."""
        if self.lockstep and self.awaiting_stamp is not None:
            return self.latency_model(self.sim_ns(self.awaiting_stamp))
        if not self.lockstep and received_wall_ns:
            return max(self.sim_ns(received_wall_ns), sim_t_ns)
        return -1
