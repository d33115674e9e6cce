"""The serial link's codec (spray_arm_driver.serial_protocol) against independent references: COBS against the
published examples (Wikipedia's "Consistent Overhead Byte Stuffing" table, from Cheshire & Baker 1999), the CRC
against the catalogue check value of CRC-16/CCITT-FALSE (Greg Cook's CRC catalogue: check("123456789") = 0x29B1)
and against binascii.crc_hqx (CPython's CRC-CCITT, the same polynomial, fed init 0xFFFF); frame round trips; the
streaming parser in any chunking and after garbage; sequence numbers across the u32 wrap; the documented example
frame of docs/SERIAL_PROTOCOL.md."""

import binascii
import re
import struct
from pathlib import Path

import pytest

from spray_arm_driver import serial_protocol as sp

ROOT = Path(__file__).resolve().parents[2]

# (data, encoded with the delimiter) from Wikipedia's COBS examples
COBS_EXAMPLES = [
    (b"\x00", b"\x01\x01\x00"),
    (b"\x00\x00", b"\x01\x01\x01\x00"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01\x00"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33\x00"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44\x00"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01\x00"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x00"),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255)) + b"\x00"),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff\x00"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01\x00"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01\x00"),
]


@pytest.mark.parametrize(("data", "wire"), COBS_EXAMPLES)
def test_cobs_matches_the_published_examples(data, wire):
    assert sp.cobs_encode(data) + b"\x00" == wire
    assert sp.cobs_decode(wire[:-1]) == data


def test_cobs_rejects_zero_and_overrun():
    with pytest.raises(sp.ProtocolError):
        sp.cobs_decode(b"\x03\x11\x00")
    with pytest.raises(sp.ProtocolError):
        sp.cobs_decode(b"\x05\x11\x22")


def test_crc16_check_value_and_crc_hqx():
    assert sp.crc16_ccitt_false(b"123456789") == 0x29B1
    for data in (b"", b"\x00", b"spray", bytes(range(256)) * 3):
        assert sp.crc16_ccitt_false(data) == binascii.crc_hqx(data, 0xFFFF)


LIMITS = tuple(sp.JointLimits(-1.0 - i, 1.0 + i, 2.0, 6.0) for i in range(4))
MESSAGES = [
    sp.Hello(seq=1),
    sp.HelloAck(seq=2, version=1, watchdog_ms=50, state_rate_hz=200, limits=LIMITS),
    sp.Command(seq=3, stamp_ns=1_234_567_890, velocities=(0.5, -0.25, 0.0, 1.0)),
    sp.Heartbeat(seq=4, uptime_ms=99),
    sp.JointStateFrame(
        seq=5,
        device_time_us=10**12,
        last_command_seq=3,
        flags=3,
        positions=(0.5, -1.0, 1.5, 0.0),
        velocities=(0.25, 0.0, -0.5, 2.0),
    ),
    sp.Status(seq=6, state=sp.STATE_WATCHDOG, watchdog_ms=50, counters=tuple(range(1, 10))),
    sp.Error(seq=7, code=sp.ERR_VERSION, about_seq=1, text="protocol version 2 not supported"),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    wire = sp.encode_frame(msg)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert sp.decode_frame(wire[:-1]) == msg


def test_parser_any_chunking_and_resync_after_garbage():
    stream = b"".join(sp.encode_frame(m) for m in MESSAGES)
    for size in (1, 2, 3, 7, 64, len(stream)):
        p = sp.FrameParser()
        got = []
        for i in range(0, len(stream), size):
            got += p.feed(stream[i : i + size])
        assert got == MESSAGES and p.stats.dropped == 0
    p = sp.FrameParser()
    wire = sp.encode_frame(MESSAGES[2])
    flipped = bytearray(wire)
    flipped[5] ^= 0x10  # one bit on the line: the CRC catches it
    got = p.feed(b"\x13\x37garbage" + wire[3:] + bytes(flipped) + wire)
    assert got == [MESSAGES[2]]
    assert p.stats.crc_errors + p.stats.framing_errors == 2


def test_parser_bounds_a_frame_without_delimiter():
    p = sp.FrameParser()
    assert p.feed(b"\x01" * 5000) == []
    assert p.feed(b"\x00" + sp.encode_frame(MESSAGES[0])) == [MESSAGES[0]]
    assert p.stats.framing_errors == 1
    assert len(p._buf) == 0


def test_wrong_length_is_a_bad_frame_not_a_command():
    payload = sp.encode_payload(MESSAGES[2])[:-1]  # a float cut short
    wire = sp.cobs_encode(payload + struct.pack("<H", sp.crc16_ccitt_false(payload))) + b"\x00"
    p = sp.FrameParser()
    assert p.feed(wire) == [] and p.stats.bad_frames == 1


def test_sequence_filter_drops_old_counts_gaps_and_wraps():
    f = sp.SequenceFilter()
    assert f.accept(0xFFFFFFFE) and f.accept(0xFFFFFFFF) and f.accept(2)  # 0 and 1 skipped over the wrap
    assert f.lost == 2
    assert not f.accept(2) and not f.accept(0xFFFFFFFF)
    assert f.old == 2
    assert f.accept(3)


def test_the_documented_example_frames():
    """Every `example: <Type>(...)` block of docs/SERIAL_PROTOCOL.md is what the codec sends."""
    text = (ROOT / "docs" / "SERIAL_PROTOCOL.md").read_text()
    blocks = re.findall(r"<!-- example (\w+) -->\s*```\s*\n(.*?)```", text, re.S)
    assert len(blocks) >= 3
    by_name = {type(m).__name__: m for m in MESSAGES}
    for name, hexdump in blocks:
        wire = bytes.fromhex(re.sub(r"[^0-9a-fA-F]", "", hexdump.split("wire:")[1]))
        assert wire == sp.encode_frame(by_name[name]), name


def test_wire_time():
    assert sp.wire_time_s(115, 115200) == pytest.approx(115 * 10 / 115200)
