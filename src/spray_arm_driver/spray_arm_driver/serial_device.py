"""The reference device: the arm controller firmware's side of docs/SERIAL_PROTOCOL.md, in Python (no rclpy).

`ReferenceDevice` is the firmware's logic: the frame parser, the session (HELLO -> HELLO_ACK with its limits),
sequence numbers (old ones dropped and counted), commands applied at once and answered by a JOINT_STATE frame that
names them, the joint-state stream at `state_rate_hz`, STATUS at 10 Hz and on every state change, ERROR frames,
and the 50 ms watchdog (no command for watchdog_ms -> motors stopped until the next command). Its motors are a
`Motors` object:

* `SimulatedMotors`: integrates the applied velocities with the acceleration limits and stops each joint at its
  limits (the program `serial_device`, below, and the unit tests);
* `ForwardedMotors`: hardware in the loop (`serial_device_node.py`): the simulator's arm.

`run_device(fd, device)` serves one end of a pseudo-terminal; `main` is the program: it opens a pty pair
(os.openpty), prints the path of the end to connect to (and links it at --link), and runs until SIGINT/SIGTERM.

    serial_device --link /tmp/arm_serial
    velocity_driver --ros-args -p backend:=serial -p serial.port:=/tmp/arm_serial
"""

from __future__ import annotations

import argparse
import math
import os
import select
import signal
import sys
import termios
import time
import tty
from collections.abc import Callable

import numpy as np

from spray_core.arm_model import Q_MAX, Q_MIN, QD_MAX, QDD_MAX

from . import serial_protocol as sp

STATUS_PERIOD_S = 0.1


class Motors:
    """The device's actuators: `apply(now, stamp_ns, velocities)` sets the velocity targets (rad/s),
    `state(now)` returns (positions, velocities) or None while unknown."""

    def apply(self, now: float, stamp_ns: int, velocities: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def state(self, now: float):  # pragma: no cover - interface
        raise NotImplementedError

    def stop(self, now: float, stamp_ns: int) -> None:
        """The firmware's stop (session start, watchdog): zero velocity."""
        self.apply(now, stamp_ns, np.zeros(len(self.qd_max)))


class SimulatedMotors(Motors):
    """Velocity-controlled joints: each tracks its target within qdd_max, integrates, and stops at its limits."""

    def __init__(self, limits, q0=None):
        self.q_min = np.array([lim.q_min for lim in limits], dtype=float)
        self.q_max = np.array([lim.q_max for lim in limits], dtype=float)
        self.qd_max = np.array([lim.qd_max for lim in limits], dtype=float)
        self.qdd_max = np.array([lim.qdd_max for lim in limits], dtype=float)
        self.q = 0.5 * (self.q_min + self.q_max) if q0 is None else np.array(q0, dtype=float)
        self.qd = np.zeros_like(self.q)
        self.target = np.zeros_like(self.q)
        self.at_limit = np.zeros(len(self.q), dtype=bool)
        self._t: float | None = None

    def apply(self, now, stamp_ns, velocities) -> None:
        self._advance(now)
        self.target = np.clip(np.asarray(velocities, dtype=float), -self.qd_max, self.qd_max)

    def state(self, now):
        self._advance(now)
        return self.q.copy(), self.qd.copy()

    def _advance(self, now: float) -> None:
        if self._t is None:
            self._t = now
        dt = now - self._t
        self._t = now
        if dt <= 0.0:
            return
        step = np.clip(self.target - self.qd, -self.qdd_max * dt, self.qdd_max * dt)
        qd_new = self.qd + step
        q = self.q + 0.5 * (self.qd + qd_new) * dt
        self.at_limit = (q <= self.q_min) | (q >= self.q_max)
        self.q = np.clip(q, self.q_min, self.q_max)
        self.qd = np.where(self.at_limit, 0.0, qd_new)  # the hard stop takes the joint's speed


class ForwardedMotors(Motors):
    """Hardware in the loop: the applied velocities go to another arm (`publish(stamp_ns, velocities)`: the
    simulator's /arm/joint_velocity_cmd), its measured joints come back through `set_state`. The firmware's
    limits stay the device's: speeds clamped to qd_max, no motion past a joint's range; the acceleration is the
    arm's own (the simulator's motor dynamics), so nothing is ramped twice."""

    def __init__(self, limits, publish: Callable[[int, np.ndarray], None]):
        self.q_min = np.array([lim.q_min for lim in limits], dtype=float)
        self.q_max = np.array([lim.q_max for lim in limits], dtype=float)
        self.qd_max = np.array([lim.qd_max for lim in limits], dtype=float)
        self.publish = publish
        self._state = None  # (q, qd), replaced whole (written by another thread)
        self.at_limit = np.zeros(len(limits), dtype=bool)
        self.commanded = False  # nothing is forwarded before the host's first command (its stamp)
        self.forwarded = 0
        self.stops = 0

    def set_state(self, q, qd) -> None:
        self._state = (np.array(q, dtype=float), np.zeros(len(q)) if qd is None else np.array(qd, dtype=float))

    def state(self, now):
        return self._state

    def apply(self, now, stamp_ns, velocities) -> None:
        v = np.clip(np.asarray(velocities, dtype=float), -self.qd_max, self.qd_max)
        st = self._state
        if st is not None:
            q = st[0]
            blocked = ((q >= self.q_max) & (v > 0.0)) | ((q <= self.q_min) & (v < 0.0))
            self.at_limit = (q >= self.q_max) | (q <= self.q_min)
            v = np.where(blocked, 0.0, v)
        self.commanded = True
        self.publish(int(stamp_ns), v)
        self.forwarded += 1

    def stop(self, now, stamp_ns) -> None:
        if self.commanded:  # before the host's first command the arm has nothing to stop (and no stamp)
            self.publish(int(stamp_ns), np.zeros(len(self.qd_max)))
            self.stops += 1


MAX_STAMP_LEAD_NS = 200_000_000  # a stamp leads the clock by at most this (else it would hold the watchdog)


def causal_time(now_ns: int, stamp_ns: int) -> float:
    """s: a clock `now_ns` that is not behind the stamp of the last command (in the same time base) it received,
    bounded: a bogus stamp cannot stop the watchdog's time. For a device in the loop with a lockstep simulator,
    whose view of /clock may lag the commands' stamps by a frame or two."""
    return max(now_ns, min(stamp_ns, now_ns + MAX_STAMP_LEAD_NS)) * 1e-9


def default_limits() -> tuple:
    """The arm's limits (spray_core.arm_model) as the device reports them in HELLO_ACK."""
    return tuple(sp.JointLimits(*map(float, v)) for v in zip(Q_MIN, Q_MAX, QD_MAX, QDD_MAX, strict=True))


class ReferenceDevice:
    """The firmware: bytes in (`receive`), bytes out (returned by `receive` and `tick`). `clock`: the firmware's
    time in s (watchdog, motors, timestamps); `pace_clock`: the line's, which paces the JOINT_STATE and STATUS
    streams (default: `clock`; in the loop with a lockstep simulator the wall clock, so the device keeps talking
    while sim time stands still)."""

    def __init__(
        self,
        motors: Motors,
        limits=None,
        watchdog_s: float = 0.05,
        state_rate_hz: int = 100,
        clock: Callable[[], float] = time.monotonic,
        version: int = sp.PROTOCOL_VERSION,
        pace_clock: Callable[[], float] | None = None,
    ):
        self.motors = motors
        self.limits = tuple(limits) if limits is not None else default_limits()
        self.n = len(self.limits)
        self.watchdog_s = float(watchdog_s)
        self.state_rate_hz = int(state_rate_hz)
        self.clock = clock
        self.pace_clock = pace_clock or clock
        self.version = version
        self.parser = sp.FrameParser()
        self.rx_seq = sp.SequenceFilter()
        self.tx_seq = 0
        self.session = False
        self.state = sp.STATE_IDLE
        self.last_command_seq = 0
        self.last_command_t: float | None = None
        self.last_stamp_ns = 0
        self.watchdog_trips = 0
        self.commands_applied = 0
        self.commands_rejected = 0
        self.max_command_gap = 0.0  # s, the longest time between two applied commands (device clock)
        self.applied: list = []  # (seq, velocities) of every applied command, for tests (bounded below)
        self.keep_applied = 0  # how many to keep (0: none)
        self._t0 = clock()
        self._next_state_t = -math.inf
        self._next_status_t = -math.inf

    # -------------------------------------------------------------------------------------------- output frames
    def _frame(self, cls, **fields) -> bytes:
        self.tx_seq = (self.tx_seq + 1) & 0xFFFFFFFF
        return sp.encode_frame(cls(seq=self.tx_seq, **fields))

    def _error(self, code: int, about: int, text: str) -> bytes:
        return self._frame(sp.Error, code=code, about_seq=about, text=text)

    def status_frame(self) -> bytes:
        st = self.parser.stats
        counters = (
            self.watchdog_trips,
            st.frames,
            st.crc_errors,
            st.framing_errors,
            self.rx_seq.old,
            self.rx_seq.lost,
            st.bad_frames,
            self.commands_applied,
            self.commands_rejected,
        )
        return self._frame(sp.Status, state=self.state, watchdog_ms=round(self.watchdog_s * 1e3), counters=counters)

    def joint_state_frame(self, now: float) -> bytes:
        st = self.motors.state(now)
        if st is None:
            return b""
        q, qd = st
        flags = sp.FLAG_WATCHDOG if self.state == sp.STATE_WATCHDOG else 0
        flags |= 0 if self.session else sp.FLAG_NO_SESSION
        if bool(np.any(getattr(self.motors, "at_limit", False))):
            flags |= sp.FLAG_LIMIT
        self._next_state_t = self.pace_clock() + 1.0 / self.state_rate_hz
        t_us = max(0, round((now - self._t0) * 1e6))
        return self._frame(
            sp.JointStateFrame,
            device_time_us=t_us,
            last_command_seq=self.last_command_seq,
            flags=flags,
            positions=tuple(q),
            velocities=tuple(qd),
        )

    # -------------------------------------------------------------------------------------------- input
    def receive(self, data: bytes) -> bytes:
        """Parse received bytes; apply what is valid; return the frames to send back."""
        out = bytearray()
        for msg in self.parser.feed(data):
            out += self._handle(msg)
        return bytes(out)

    def _handle(self, msg) -> bytes:
        now = self.clock()
        if isinstance(msg, sp.Hello):
            return self._hello(msg, now)
        if msg.type >= 0x80:  # a device's frame sent to the device
            self.commands_rejected += isinstance(msg, sp.Command)
            return self._error(sp.ERR_TYPE, msg.seq, f"frame type 0x{msg.type:02x} is device -> host")
        if not self.session:
            self.commands_rejected += isinstance(msg, sp.Command)
            return self._error(sp.ERR_NO_SESSION, msg.seq, "no session: send HELLO first")
        if not self.rx_seq.accept(msg.seq):
            return b""  # replayed or old: dropped, counted (STATUS rx_old_seq)
        if isinstance(msg, sp.Heartbeat):
            return b""
        return self._command(msg, now)

    def _hello(self, msg: sp.Hello, now: float) -> bytes:
        ack = self._frame(
            sp.HelloAck,
            version=self.version,
            watchdog_ms=round(self.watchdog_s * 1e3),
            state_rate_hz=self.state_rate_hz,
            limits=self.limits,
        )
        if msg.version != self.version:
            self.session = False
            self.state = sp.STATE_IDLE
            text = f"protocol version {msg.version} not supported: this device speaks {self.version}"
            return ack + self._error(sp.ERR_VERSION, msg.seq, text)
        # a (new) session: motors stopped, the host's numbering starts again from the HELLO's
        self.session = True
        self.rx_seq.reset(msg.seq)
        self.last_command_t = None
        self.motors.stop(now, self.last_stamp_ns)
        self.state = sp.STATE_RUNNING
        return ack + self.status_frame()

    def _command(self, msg: sp.Command, now: float) -> bytes:
        if len(msg.velocities) != self.n:
            self.commands_rejected += 1
            return self._error(sp.ERR_LENGTH, msg.seq, f"command for {len(msg.velocities)} joints, device has {self.n}")
        if not sp.finite_velocities(msg.velocities):
            self.commands_rejected += 1
            return self._error(sp.ERR_NON_FINITE, msg.seq, "non-finite velocity: not applied")
        self.last_stamp_ns = msg.stamp_ns
        now = self.clock()  # (a clock that is never behind the stamps it has seen: serial_device_node)
        self.motors.apply(now, msg.stamp_ns, np.asarray(msg.velocities, dtype=float))
        if self.last_command_t is not None:
            self.max_command_gap = max(self.max_command_gap, now - self.last_command_t)
        self.commands_applied += 1
        self.last_command_seq = msg.seq
        self.last_command_t = now
        if self.keep_applied:
            self.applied.append((msg.seq, msg.velocities))
            del self.applied[: -self.keep_applied]
        out = b""
        if self.state != sp.STATE_RUNNING:
            self.state = sp.STATE_RUNNING
            out = self.status_frame()
        return out + self.joint_state_frame(now)  # the answer: this command is applied

    # -------------------------------------------------------------------------------------------- time
    def tick(self) -> bytes:
        """The control loop's step: the watchdog, the joint-state stream, the status."""
        now = self.clock()
        out = bytearray()
        stale = self.last_command_t is not None and now - self.last_command_t > self.watchdog_s
        if self.session and self.state == sp.STATE_RUNNING and stale:
            self.motors.stop(now, self.last_stamp_ns)  # the watchdog: motors stopped
            self.state = sp.STATE_WATCHDOG
            self.watchdog_trips += 1
            out += self.status_frame()
            self._next_status_t = self.pace_clock() + STATUS_PERIOD_S
        pace = self.pace_clock()
        if pace >= self._next_state_t:
            out += self.joint_state_frame(now)
        if pace >= self._next_status_t:
            out += self.status_frame()
            self._next_status_t = pace + STATUS_PERIOD_S
        return bytes(out)

    def time_to_next(self) -> float:
        """s until the next tick has something to do (the watchdog, a stream frame), on their own clocks."""
        running = self.state == sp.STATE_RUNNING and self.last_command_t is not None
        wd = self.last_command_t + self.watchdog_s - self.clock() if running else math.inf
        return min(min(self._next_state_t, self._next_status_t) - self.pace_clock(), wd)


# ------------------------------------------------------------------------------------------------ the pty
def open_pty(link: str | None = None) -> tuple[int, str]:
    """A pseudo-terminal pair in raw mode: (the device's fd, the path the host opens); `link`: a symlink to it."""
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)  # no echo, no line discipline: binary frames pass untouched
    path = os.ttyname(slave)
    if link:
        tmp = f"{link}.tmp{os.getpid()}"
        os.symlink(path, tmp)
        os.replace(tmp, link)  # atomic: a host waiting for the link never sees a half-made one
    # closed here: the host's open sets its own termios (pyserial: raw); until then reads give EIO (run_device)
    os.close(slave)
    return master, path


class LineNoise:
    """Fault injection for tests and demos: one byte of every `every`-th outgoing frame flipped (a noisy line)."""

    def __init__(self, every: int):
        self.every = int(every)
        self.frames = 0
        self.corrupted = 0

    def __call__(self, data: bytes) -> bytes:
        out = bytearray()
        for frame in data.split(b"\x00")[:-1]:
            self.frames += 1
            frame = bytearray(frame)
            if self.every and self.frames % self.every == 0 and frame:
                i = len(frame) // 2
                frame[i] ^= 0x5A if frame[i] != 0x5A else 0xA5  # never 0x00: the frame stays one frame
                self.corrupted += 1
            out += frame + b"\x00"
        return bytes(out)


def run_device(
    fd: int,
    device: ReferenceDevice,
    stop: Callable[[], bool],
    max_wait: float = 0.001,
    line: Callable[[bytes], bytes] | None = None,
) -> None:
    """Serve the device on `fd` until stop(): read what arrives, answer, tick at least every `max_wait` s;
    `line`: what the line does to the bytes sent (LineNoise)."""
    while not stop():
        timeout = max(0.0, min(max_wait, device.time_to_next()))
        ready, _, _ = select.select([fd], [], [], timeout)
        out = b""
        if ready:
            try:
                data = os.read(fd, 4096)
            except OSError:  # EIO: no host has the other end open (yet)
                data = b""
                time.sleep(max_wait)
            out += device.receive(data)
        out += device.tick()
        if out:
            _write_all(fd, line(out) if line is not None else out)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            select.select([], [fd], [], 0.01)
            continue
        view = view[n:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="serial_device",
        description="The reference arm controller (docs/SERIAL_PROTOCOL.md) with simulated motors on a pty.",
    )
    ap.add_argument("--link", help="symlink to the pty's path (the host's serial.port)")
    ap.add_argument("--watchdog", type=float, default=0.05, help="s without a command -> motors stopped")
    ap.add_argument("--state-rate", type=int, default=100, help="Hz of the joint-state stream")
    ap.add_argument("--corrupt-every", type=int, default=0, help="flip a byte in every N-th frame sent (0: none)")
    args = ap.parse_args(argv)
    if not 0.001 <= args.watchdog <= 60.0 or not 1 <= args.state_rate <= 5000 or args.corrupt_every < 0:
        ap.error("--watchdog in [0.001, 60] s, --state-rate in [1, 5000] Hz, --corrupt-every >= 0")
    stopped = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopped.append(True))
    limits = default_limits()
    device = ReferenceDevice(SimulatedMotors(limits), limits, args.watchdog, args.state_rate)
    fd, path = open_pty(args.link)
    print(path, flush=True)
    noise = LineNoise(args.corrupt_every)
    try:
        run_device(fd, device, lambda: bool(stopped), line=noise)
        st = device.parser.stats
        print(
            f"device stopped: commands_applied {device.commands_applied}, rejected {device.commands_rejected}, "
            f"watchdog_trips {device.watchdog_trips}, rx_dropped {st.dropped}, rx_old_seq {device.rx_seq.old}, "
            f"rx_lost {device.rx_seq.lost}, corrupted_sent {noise.corrupted}",
            flush=True,
        )
    finally:
        if args.link and os.path.islink(args.link):
            os.unlink(args.link)
    return 0


if __name__ == "__main__":
    sys.exit(main())
