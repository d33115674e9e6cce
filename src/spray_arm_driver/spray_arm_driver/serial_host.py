"""The host's end of the serial link (docs/SERIAL_PROTOCOL.md), no rclpy: handshake, commands out, frames in.

    link = HostLink(transport, joints=4)          # transport: read(n) with a timeout, write(bytes) (pyserial)
    ack = link.handshake(timeout=1.0)             # LinkError with the reason if the device does not answer
    link.start_reader(on_state=callback)          # reader thread: JOINT_STATE / STATUS / ERROR frames, heartbeats
    seq = link.send_command(stamp_ns, velocities)
    link.counters()                               # losses by cause, both directions; round-trip figures

Every received frame goes through the parser (bad COBS, CRC, type or length: counted, dropped) and the device's
sequence numbers (old or replayed: counted, dropped; gaps: counted as lost). A command's round trip is the time from
its write to the first JOINT_STATE frame whose `last_command_seq` names it (or a later command).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable

import numpy as np

from spray_core.config import ConfigError

from . import serial_protocol as sp

MAX_PENDING = 256  # commands awaiting their JOINT_STATE answer (older ones are forgotten: counted unanswered)


class LinkError(ConfigError):
    """The link cannot be used: no answer to HELLO, a version or joint count mismatch (the message says which).
    A ConfigError, so a node refuses to start with one clear line (the port or the device is wrong)."""


class HostLink:
    def __init__(self, transport, joints: int, clock: Callable[[], float] = time.monotonic, heartbeat_period=0.1):
        self.transport = transport
        self.joints = int(joints)
        self.clock = clock
        self.heartbeat_period = float(heartbeat_period)
        self.parser = sp.FrameParser()
        self.rx_seq = sp.SequenceFilter()
        self.tx_seq = 0
        self.ack: sp.HelloAck | None = None
        self._write_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._pending: OrderedDict[int, float] = OrderedDict()  # command seq -> write time
        self.rtt = deque(maxlen=4096)  # s, command written -> JOINT_STATE naming it
        self.last_state: sp.JointStateFrame | None = None
        self.last_state_t: float | None = None
        self.last_rx_t: float | None = None
        self.status: sp.Status | None = None
        self.errors = 0
        self.last_error: sp.Error | None = None
        self.commands_sent = 0
        self.unanswered = 0  # commands forgotten without an answer naming them (or a later one)
        self.unexpected = 0  # well-formed frames that make no sense here (a host frame, a HELLO_ACK mid-session)
        self.write_errors = 0
        self._last_tx_t = -float("inf")
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._on_state: Callable | None = None

    # -------------------------------------------------------------------------------------------- sending
    def _next_seq(self) -> int:
        self.tx_seq = (self.tx_seq + 1) & 0xFFFFFFFF or 1  # 0 means "no command" in JOINT_STATE
        return self.tx_seq

    def _write(self, msg) -> None:
        data = sp.encode_frame(msg)
        with self._write_lock:
            self.transport.write(data)
            self._last_tx_t = self.clock()

    def send_command(self, stamp_ns: int, velocities) -> int:
        v = tuple(float(x) for x in np.asarray(velocities, dtype=float))
        if len(v) != self.joints:
            raise ValueError(f"command for {len(v)} joints, the device has {self.joints}")
        with self._write_lock:
            seq = self._next_seq()
            data = sp.encode_frame(sp.Command(seq=seq, stamp_ns=int(stamp_ns), velocities=v))
            t = self.clock()
            with self._state_lock:
                self._pending[seq] = t
                while len(self._pending) > MAX_PENDING:
                    self._pending.popitem(last=False)
                    self.unanswered += 1
            self.transport.write(data)
            self._last_tx_t = t
        self.commands_sent += 1
        return seq

    def heartbeat(self) -> None:
        with self._write_lock:
            seq = self._next_seq()
        self._write(sp.Heartbeat(seq=seq, uptime_ms=int(self.clock() * 1e3)))

    # -------------------------------------------------------------------------------------------- handshake
    def handshake(self, timeout: float = 1.0, interval: float = 0.1, version: int = sp.PROTOCOL_VERSION):
        """HELLO until HELLO_ACK (every `interval` s, for `timeout` s); checks version and joint count."""
        deadline = self.clock() + timeout
        next_hello = -float("inf")
        ack: sp.HelloAck | None = None
        error: sp.Error | None = None
        while ack is None and error is None and self.clock() < deadline:
            if self.clock() >= next_hello:
                with self._write_lock:
                    seq = self._next_seq()
                self._write(sp.Hello(seq=seq, version=version))
                next_hello = self.clock() + interval
            data = self.transport.read(max(1, getattr(self.transport, "in_waiting", 0) or 1))
            batch = self.parser.feed(data or b"")
            for i, msg in enumerate(batch):
                if isinstance(msg, sp.Error) and msg.code == sp.ERR_VERSION:
                    error = msg
                elif isinstance(msg, sp.HelloAck) and ack is None:
                    ack, rest = msg, batch[i + 1 :]
        if ack is None:
            raise LinkError(
                f"no HELLO_ACK from the device within {timeout:g} s ({self.parser.stats.bytes_in} bytes received, "
                f"{self.parser.stats.dropped} bad frames): is the port right and the controller powered?"
            )
        if ack.version != version or error is not None:
            why = f": {error.text}" if error is not None else ""
            raise LinkError(f"protocol version mismatch: host speaks {version}, device {ack.version}{why}")
        if ack.joints != self.joints:
            raise LinkError(f"joint count mismatch: the device has {ack.joints} joints, the driver {self.joints}")
        self.ack = ack
        self.rx_seq.reset(ack.seq)
        self.last_rx_t = self.clock()
        self._handle(rest, self.clock())  # what came with the HELLO_ACK (its STATUS)
        return ack

    # -------------------------------------------------------------------------------------------- receiving
    def receive(self, data: bytes) -> list:
        """Handle received bytes; returns the accepted messages."""
        return self._handle(self.parser.feed(data), self.clock())

    def _handle(self, messages, now: float) -> list:
        accepted = []
        for msg in messages:
            if msg.type < 0x80 or isinstance(msg, sp.HelloAck):
                self.unexpected += 1  # (a late HELLO_ACK answers a repeated HELLO: harmless, dropped)
                continue
            if not self.rx_seq.accept(msg.seq):
                continue
            self.last_rx_t = now
            accepted.append(msg)
            if isinstance(msg, sp.JointStateFrame):
                self._on_joint_state(msg, now)
            elif isinstance(msg, sp.Status):
                self.status = msg
            elif isinstance(msg, sp.Error):
                self.errors += 1
                self.last_error = msg
        return accepted

    def _on_joint_state(self, msg: sp.JointStateFrame, now: float) -> None:
        if len(msg.positions) != self.joints:
            self.unexpected += 1
            return
        with self._state_lock:
            self.last_state, self.last_state_t = msg, now
            # every pending command up to the one applied is answered by this frame (RFC 1982 order)
            while self._pending:
                seq, t = next(iter(self._pending.items()))
                if seq != msg.last_command_seq and not sp.seq_newer(msg.last_command_seq, seq):
                    break
                self._pending.popitem(last=False)
                if seq == msg.last_command_seq:
                    self.rtt.append(now - t)
                else:
                    self.unanswered += 1  # superseded before the device applied it (or lost on the way)
        if self._on_state is not None:
            self._on_state(msg, now)

    # -------------------------------------------------------------------------------------------- the thread
    def start_reader(self, on_state: Callable | None = None) -> None:
        self._on_state = on_state
        self._thread = threading.Thread(target=self._read_loop, name="serial reader", daemon=True)
        self._thread.start()

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.transport.read(max(1, getattr(self.transport, "in_waiting", 0) or 1))
                if data:
                    self.receive(data)
                if self.clock() - self._last_tx_t >= self.heartbeat_period:
                    self.heartbeat()
            except Exception as exc:  # noqa: BLE001 - the port went away: said on diagnostics, the thread ends
                self.write_errors += 1
                self.reader_error = f"{type(exc).__name__}: {exc}"
                if self._stop.wait(0.05):
                    return

    reader_error = ""

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    # -------------------------------------------------------------------------------------------- figures
    def silence(self) -> float:
        """s since the last accepted frame from the device (inf before the handshake)."""
        return float("inf") if self.last_rx_t is None else self.clock() - self.last_rx_t

    def counters(self) -> dict:
        st = self.parser.stats
        out = {
            "commands_sent": self.commands_sent,
            "rx_frames": st.frames,
            "rx_crc_errors": st.crc_errors,
            "rx_framing_errors": st.framing_errors,
            "rx_bad_frames": st.bad_frames,
            "rx_old_seq": self.rx_seq.old,
            "rx_lost": self.rx_seq.lost,
            "rx_unexpected": self.unexpected,
            "commands_unanswered": self.unanswered,
            "device_errors": self.errors,
        }
        if self.status is not None:
            for name in sp.STATUS_COUNTERS:
                out[f"device_{name}"] = self.status.counter(name)
            out["device_state"] = self.status.state
        rtt = list(self.rtt)
        if rtt:
            out["rtt_ms_median"] = float(np.median(rtt) * 1e3)
            out["rtt_ms_p99"] = float(np.percentile(rtt, 99) * 1e3)
        return out
