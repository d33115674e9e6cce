"""The serial link between the driver (host) and the arm's DSP/microcontroller (device): the codec, no rclpy.

The protocol is documented in docs/SERIAL_PROTOCOL.md (byte layouts, example frames); in short, a frame on the wire
is COBS(payload + CRC-16/CCITT-FALSE(payload), little endian) followed by one 0x00 delimiter, and a payload is
`type (u8), seq (u32 LE), body`. All multi-byte fields are little endian, floats IEEE-754 float32.

    wire = encode_frame(Command(seq=7, stamp_ns=123, velocities=(0.1, 0.0, 0.0, 0.0)))
    parser = FrameParser()
    for message in parser.feed(wire[:5]) + parser.feed(wire[5:]):   # any chunking
        ...
    parser.stats                                                      # every loss counted by cause

`FrameParser` turns bytes in any chunking into messages and resynchronises at the next 0x00 after garbage; a frame
whose COBS, CRC, type or length is wrong yields no message and is counted. `SequenceFilter` drops replayed or old
sequence numbers (serial number arithmetic, RFC 1982, so the u32 may wrap) and counts the gaps.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

PROTOCOL_VERSION = 1
MAX_JOINTS = 16
MAX_PAYLOAD = 512  # bytes before the CRC: longer runs between delimiters are garbage (bounded parser memory)
MAX_ERROR_TEXT = 96  # bytes of UTF-8 in an ERROR frame

# Frame types: host -> device below 0x80, device -> host from 0x80.
HELLO = 0x01
COMMAND = 0x02
HEARTBEAT = 0x03
HELLO_ACK = 0x81
JOINT_STATE = 0x82
STATUS = 0x83
ERROR = 0x84

# JOINT_STATE flags
FLAG_WATCHDOG = 0x01  # the watchdog has stopped the motors (no command for watchdog_ms)
FLAG_LIMIT = 0x02  # a joint is held at its limit
FLAG_NO_SESSION = 0x04  # no HELLO yet: commands are refused

# STATUS states
STATE_IDLE = 0  # no session (no HELLO yet)
STATE_RUNNING = 1  # commands are applied
STATE_WATCHDOG = 2  # commands stopped for watchdog_ms: motors stopped until the next command
STATE_FAULT = 3

# ERROR codes
ERR_VERSION = 1  # HELLO with another protocol version
ERR_LENGTH = 2  # a frame of a known type with the wrong length (e.g. a command for another joint count)
ERR_TYPE = 3  # unknown or wrong-direction frame type
ERR_NO_SESSION = 4  # a command before the HELLO
ERR_NON_FINITE = 5  # a command with a NaN or infinite velocity: not applied

_HEADER = struct.Struct("<BI")
_HELLO = struct.Struct("<H")
_HELLO_ACK = struct.Struct("<HBHH")  # version, joints, watchdog_ms, state_rate_hz; then joints x 4 f32 limits
_COMMAND = struct.Struct("<q")  # host stamp ns; then joints x f32
_HEARTBEAT = struct.Struct("<I")
_JOINT_STATE = struct.Struct("<QIB")  # device time us, last applied command seq, flags; then 2 x joints x f32
_STATUS = struct.Struct("<BH9I")
_ERROR = struct.Struct("<BI")  # code, seq of the offending frame; then UTF-8 text


class ProtocolError(ValueError):
    """A frame or field that does not follow the protocol (the message says which and why)."""


# ---------------------------------------------------------------------------------------------------- CRC, COBS
def _crc16_table() -> tuple:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc16_table()


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") = 0x29B1."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[(crc >> 8) ^ b]
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): no 0x00 in the output, <= 1 byte per 254."""
    out = bytearray(b"\x00")
    code_at, code = 0, 1
    last = len(data) - 1
    for i, b in enumerate(data):
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
            continue
        out.append(b)
        code += 1
        if code == 0xFF and i < last:  # a full block: a new one only if data follows (no empty last block)
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """The inverse of cobs_encode (without the delimiter); ProtocolError on a 0x00 or a code past the end."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("COBS: 0x00 inside a frame")
        end = i + code
        if end > n:
            raise ProtocolError(f"COBS: code {code} at {i} runs past the end ({n} bytes)")
        block = data[i + 1 : end]
        if 0 in block:
            raise ProtocolError("COBS: 0x00 inside a frame")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Hello:
    seq: int
    version: int = PROTOCOL_VERSION
    type = HELLO


@dataclass(frozen=True)
class JointLimits:
    q_min: float
    q_max: float
    qd_max: float
    qdd_max: float


@dataclass(frozen=True)
class HelloAck:
    seq: int
    version: int
    watchdog_ms: int
    state_rate_hz: int
    limits: tuple  # JointLimits per joint, in the host's joint order (spray_core.arm_model.ACTIVE_JOINTS)
    type = HELLO_ACK

    @property
    def joints(self) -> int:
        return len(self.limits)


@dataclass(frozen=True)
class Command:
    seq: int
    stamp_ns: int  # the host's stamp of the command (the twist it answers); opaque to the device, echoed by a bridge
    velocities: tuple  # rad/s per joint
    type = COMMAND


@dataclass(frozen=True)
class Heartbeat:
    seq: int
    uptime_ms: int = 0
    type = HEARTBEAT


@dataclass(frozen=True)
class JointStateFrame:
    seq: int
    device_time_us: int
    last_command_seq: int  # the sequence number of the last command applied (0: none yet)
    flags: int
    positions: tuple  # rad
    velocities: tuple  # rad/s
    type = JOINT_STATE


STATUS_COUNTERS = (
    "watchdog_trips",
    "rx_frames",
    "rx_crc_errors",
    "rx_framing_errors",
    "rx_old_seq",
    "rx_lost",
    "rx_bad_frames",
    "commands_applied",
    "commands_rejected",
)


@dataclass(frozen=True)
class Status:
    seq: int
    state: int
    watchdog_ms: int
    counters: tuple  # STATUS_COUNTERS, each u32
    type = STATUS

    def counter(self, name: str) -> int:
        return self.counters[STATUS_COUNTERS.index(name)]


@dataclass(frozen=True)
class Error:
    seq: int
    code: int
    about_seq: int  # the sequence number of the frame the error is about (0: none)
    text: str = ""
    type = ERROR


def _floats(values, count: int | None, what: str) -> bytes:
    values = tuple(float(v) for v in values)
    if count is not None and len(values) != count:
        raise ProtocolError(f"{what}: {len(values)} values, expected {count}")
    return struct.pack(f"<{len(values)}f", *values)


def encode_payload(msg) -> bytes:
    """The payload (type, seq, body) of a message, before the CRC and COBS."""
    head = _HEADER.pack(msg.type, msg.seq & 0xFFFFFFFF)
    if isinstance(msg, Hello):
        return head + _HELLO.pack(msg.version)
    if isinstance(msg, HelloAck):
        if not 0 < len(msg.limits) <= MAX_JOINTS:
            raise ProtocolError(f"HELLO_ACK: {len(msg.limits)} joints, 1..{MAX_JOINTS} allowed")
        body = _HELLO_ACK.pack(msg.version, len(msg.limits), msg.watchdog_ms, msg.state_rate_hz)
        for lim in msg.limits:
            body += struct.pack("<4f", lim.q_min, lim.q_max, lim.qd_max, lim.qdd_max)
        return head + body
    if isinstance(msg, Command):
        if not 0 < len(msg.velocities) <= MAX_JOINTS:
            raise ProtocolError(f"COMMAND: {len(msg.velocities)} joints, 1..{MAX_JOINTS} allowed")
        return head + _COMMAND.pack(int(msg.stamp_ns)) + _floats(msg.velocities, None, "COMMAND")
    if isinstance(msg, Heartbeat):
        return head + _HEARTBEAT.pack(msg.uptime_ms & 0xFFFFFFFF)
    if isinstance(msg, JointStateFrame):
        n = len(msg.positions)
        body = _JOINT_STATE.pack(msg.device_time_us, msg.last_command_seq & 0xFFFFFFFF, msg.flags)
        return head + body + _floats(msg.positions, n, "JOINT_STATE") + _floats(msg.velocities, n, "JOINT_STATE")
    if isinstance(msg, Status):
        counters = [min(int(c), 0xFFFFFFFF) for c in msg.counters]
        return head + _STATUS.pack(msg.state, msg.watchdog_ms, *counters)
    if isinstance(msg, Error):
        text = msg.text.encode("utf-8")[:MAX_ERROR_TEXT]
        return head + _ERROR.pack(msg.code, msg.about_seq & 0xFFFFFFFF) + text
    raise ProtocolError(f"cannot encode {type(msg).__name__}")


def encode_frame(msg) -> bytes:
    """The bytes on the wire: COBS(payload + CRC16 LE) + 0x00."""
    payload = encode_payload(msg)
    return cobs_encode(payload + struct.pack("<H", crc16_ccitt_false(payload))) + b"\x00"


def _unpack_floats(body: bytes, count: int) -> tuple:
    return struct.unpack(f"<{count}f", body[: 4 * count])


def _decode_hello_ack(seq: int, body: bytes) -> HelloAck:
    if len(body) < _HELLO_ACK.size:
        raise ProtocolError(f"HELLO_ACK: {len(body)} bytes, at least {_HELLO_ACK.size}")
    version, joints, watchdog_ms, rate = _HELLO_ACK.unpack_from(body)
    rest = body[_HELLO_ACK.size :]
    if not 0 < joints <= MAX_JOINTS or len(rest) != 16 * joints:
        raise ProtocolError(f"HELLO_ACK: {joints} joints with {len(rest)} bytes of limits (16 per joint)")
    values = _unpack_floats(rest, 4 * joints)
    limits = tuple(JointLimits(*values[4 * i : 4 * i + 4]) for i in range(joints))
    return HelloAck(seq, version, watchdog_ms, rate, limits)


def _decode_body(kind: int, seq: int, body: bytes):  # noqa: C901 - one branch per frame type
    n = len(body)
    if kind == HELLO:
        if n != _HELLO.size:
            raise ProtocolError(f"HELLO: {n} bytes, expected {_HELLO.size}")
        return Hello(seq, *_HELLO.unpack(body))
    if kind == HELLO_ACK:
        return _decode_hello_ack(seq, body)
    if kind == COMMAND:
        joints, extra = divmod(n - _COMMAND.size, 4)
        if n < _COMMAND.size + 4 or extra or joints > MAX_JOINTS:
            raise ProtocolError(f"COMMAND: {n} bytes, expected 8 + 4 per joint")
        (stamp,) = _COMMAND.unpack_from(body)
        return Command(seq, stamp, _unpack_floats(body[_COMMAND.size :], joints))
    if kind == HEARTBEAT:
        if n != _HEARTBEAT.size:
            raise ProtocolError(f"HEARTBEAT: {n} bytes, expected {_HEARTBEAT.size}")
        return Heartbeat(seq, *_HEARTBEAT.unpack(body))
    if kind == JOINT_STATE:
        joints, extra = divmod(n - _JOINT_STATE.size, 8)
        if n < _JOINT_STATE.size + 8 or extra or joints > MAX_JOINTS:
            raise ProtocolError(f"JOINT_STATE: {n} bytes, expected 13 + 8 per joint")
        t_us, last, flags = _JOINT_STATE.unpack_from(body)
        values = _unpack_floats(body[_JOINT_STATE.size :], 2 * joints)
        return JointStateFrame(seq, t_us, last, flags, values[:joints], values[joints:])
    if kind == STATUS:
        if n != _STATUS.size:
            raise ProtocolError(f"STATUS: {n} bytes, expected {_STATUS.size}")
        state, watchdog_ms, *counters = _STATUS.unpack(body)
        return Status(seq, state, watchdog_ms, tuple(counters))
    if kind == ERROR:
        if n < _ERROR.size or n > _ERROR.size + MAX_ERROR_TEXT:
            raise ProtocolError(f"ERROR: {n} bytes, expected {_ERROR.size}..{_ERROR.size + MAX_ERROR_TEXT}")
        code, about = _ERROR.unpack_from(body)
        return Error(seq, code, about, body[_ERROR.size :].decode("utf-8", errors="replace"))
    raise ProtocolError(f"unknown frame type 0x{kind:02x}")


def decode_payload(payload: bytes):
    """A message from a payload (after COBS and the CRC check); ProtocolError if malformed."""
    if len(payload) < _HEADER.size:
        raise ProtocolError(f"payload of {len(payload)} bytes, at least {_HEADER.size}")
    kind, seq = _HEADER.unpack_from(payload)
    return _decode_body(kind, seq, payload[_HEADER.size :])


class CrcError(ProtocolError):
    pass


class FramingError(ProtocolError):
    pass


def decode_frame(frame: bytes):
    """A message from one frame's bytes between delimiters (without the 0x00)."""
    try:
        raw = cobs_decode(frame)
    except ProtocolError as exc:
        raise FramingError(str(exc)) from None
    if len(raw) < _HEADER.size + 2:
        raise FramingError(f"frame of {len(raw)} bytes, at least {_HEADER.size + 2}")
    payload, (crc,) = raw[:-2], struct.unpack("<H", raw[-2:])
    if crc16_ccitt_false(payload) != crc:
        raise CrcError(f"CRC 0x{crc:04x}, computed 0x{crc16_ccitt_false(payload):04x}")
    return decode_payload(payload)


# ---------------------------------------------------------------------------------------------------- streams
@dataclass
class ParserStats:
    frames: int = 0  # valid frames decoded
    crc_errors: int = 0
    framing_errors: int = 0  # bad COBS, too short, or longer than MAX_PAYLOAD (garbage between delimiters)
    bad_frames: int = 0  # right CRC, but an unknown type or a wrong length
    bytes_in: int = 0
    last_error: str = ""

    @property
    def dropped(self) -> int:
        return self.crc_errors + self.framing_errors + self.bad_frames


@dataclass
class FrameParser:
    """Bytes in any chunking -> messages. After garbage, the next 0x00 resynchronises; nothing raises."""

    max_frame: int = 2 * (MAX_PAYLOAD + 2)  # encoded bytes between delimiters (COBS adds <= 1 per 254)
    stats: ParserStats = field(default_factory=ParserStats)
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False

    def feed(self, data: bytes) -> list:
        out = []
        self.stats.bytes_in += len(data)
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            start = end + 1
            msg = self._finish()
            if msg is not None:
                out.append(msg)

    def _append(self, chunk: bytes) -> None:
        if self._overflow:
            return
        if len(self._buf) + len(chunk) > self.max_frame:
            self._overflow = True
            self._buf.clear()
            return
        self._buf += chunk

    def _finish(self):
        frame, overflow = bytes(self._buf), self._overflow
        self._buf.clear()
        self._overflow = False
        if overflow:
            return self._count("framing_errors", f"more than {self.max_frame} bytes without a delimiter")
        if not frame:  # back-to-back delimiters (a sender may flush the line with a 0x00): no frame
            return None
        try:
            msg = decode_frame(frame)
        except CrcError as exc:
            return self._count("crc_errors", str(exc))
        except FramingError as exc:
            return self._count("framing_errors", str(exc))
        except (ProtocolError, struct.error) as exc:
            return self._count("bad_frames", str(exc))
        self.stats.frames += 1
        return msg

    def _count(self, name: str, error: str):
        setattr(self.stats, name, getattr(self.stats, name) + 1)
        self.stats.last_error = f"{name}: {error}"
        return None


def seq_newer(seq: int, last: int) -> bool:
    """RFC 1982 serial number arithmetic on u32: seq is after last (and within half the space)."""
    d = (seq - last) & 0xFFFFFFFF
    return 0 < d < 0x80000000


@dataclass
class SequenceFilter:
    """One direction's sequence numbers: accept only newer ones; count the replayed/old ones and the gaps."""

    last: int | None = None
    old: int = 0  # replayed or older than the last accepted: dropped
    lost: int = 0  # numbers skipped between accepted frames (frames lost on the line)

    def reset(self, seq: int) -> None:
        """A new session (HELLO / HELLO_ACK): its frame's seq is the new reference."""
        self.last = seq & 0xFFFFFFFF

    def accept(self, seq: int) -> bool:
        if self.last is None:
            self.last = seq
            return True
        if not seq_newer(seq, self.last):
            self.old += 1
            return False
        self.lost += ((seq - self.last) & 0xFFFFFFFF) - 1
        self.last = seq
        return True


def finite_velocities(values) -> bool:
    return all(math.isfinite(v) for v in values)


def wire_time_s(frame_bytes: int, baud: int) -> float:
    """Time a frame takes on an 8N1 UART: 10 bits per byte (start, 8 data, stop)."""
    return frame_bytes * 10.0 / float(baud)
