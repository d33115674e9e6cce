"""Fuzzing both ends of the serial link with hypothesis: the device's parser (reference firmware) and the host's
(HostLink) get random bytes, truncated, corrupted, concatenated, replayed and reordered frames in random chunks.
Nothing raises; nothing is executed or accepted that was not sent intact, and never twice or out of order; every
delimited frame is either decoded or counted as dropped, and every decoded one is applied, counted as old or
refused. (CRC-16 lets a random corruption through with probability 2^-16 per frame, and then COBS, the type and
the length must fit too: the originals comparison below is exact.)"""

import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spray_arm_driver import serial_protocol as sp
from spray_arm_driver.serial_device import ReferenceDevice, SimulatedMotors, default_limits
from spray_arm_driver.serial_host import HostLink

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
floats = st.floats(-3.0, 3.0, allow_nan=False, width=32)


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def new_device():
    clock = Clock()
    limits = default_limits()
    device = ReferenceDevice(SimulatedMotors(limits), limits, clock=clock)
    device.keep_applied = 10**6
    device.receive(sp.encode_frame(sp.Hello(seq=1)))
    return device


@st.composite
def mangled_streams(draw, make_frame):
    """(stream, originals): valid frames (seq 2..), some corrupted, cut, repeated or swapped, and garbage."""
    n = draw(st.integers(1, 12))
    originals = [make_frame(draw, seq) for seq in range(2, 2 + n)]
    pieces = []
    for msg in originals:
        wire = bytearray(sp.encode_frame(msg))
        action = draw(st.sampled_from(["keep", "keep", "flip", "cut", "replay", "garbage", "drop"]))
        if action == "flip":
            i = draw(st.integers(0, len(wire) - 1))
            wire[i] ^= draw(st.integers(1, 255))
        elif action == "cut":
            wire = wire[: draw(st.integers(0, len(wire) - 1))]
        elif action == "garbage":
            pieces.append(draw(st.binary(max_size=40)))
        elif action == "drop":
            continue
        pieces.append(bytes(wire))
        if action == "replay":
            pieces.append(bytes(wire))
    if len(pieces) > 1 and draw(st.booleans()):  # two frames reordered: the later seq first
        i = draw(st.integers(0, len(pieces) - 2))
        pieces[i], pieces[i + 1] = pieces[i + 1], pieces[i]
    stream = b"".join(pieces)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    return chunks, originals


def command(draw, seq):
    return sp.Command(
        seq=seq, stamp_ns=draw(st.integers(0, 2**62)), velocities=tuple(draw(st.lists(floats, min_size=4, max_size=4)))
    )


def joint_state(draw, seq):
    return sp.JointStateFrame(
        seq=seq,
        device_time_us=draw(st.integers(0, 2**40)),
        last_command_seq=0,
        flags=draw(st.integers(0, 7)),
        positions=tuple(draw(st.lists(floats, min_size=4, max_size=4))),
        velocities=tuple(draw(st.lists(floats, min_size=4, max_size=4))),
    )


def delimited_frames(chunks) -> int:
    return sum(1 for part in b"".join(chunks).split(b"\x00")[:-1] if part)


@SETTINGS
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=10))
def test_device_survives_random_bytes(data, sizes):
    device = new_device()
    applied_before = device.commands_applied
    i = 0
    for size in [*sizes, len(data)]:
        device.receive(data[i : i + size])
        i += size
    device.tick()
    st_ = device.parser.stats
    assert st_.frames + st_.dropped >= 1  # the HELLO at least
    for _seq, v in device.applied[applied_before:]:  # a random frame passing CRC, COBS, type and length: only so
        assert len(v) == 4 and sp.finite_velocities(v)


@SETTINGS
@given(mangled_streams(command))
def test_device_executes_only_intact_commands_once_in_order_and_counts_the_rest(case):
    chunks, originals = case
    device = new_device()
    for chunk in chunks:
        device.receive(chunk)
    sent = {m.seq: m.velocities for m in originals}
    seqs = [seq for seq, _ in device.applied]
    assert seqs == sorted(set(seqs))  # never twice, never backwards
    for seq, v in device.applied:
        assert sent[seq] == tuple(np.float32(x) for x in v)  # only what was sent, exactly
    st_ = device.parser.stats
    assert st_.frames - 1 + st_.dropped == delimited_frames(chunks)  # (- the HELLO) every frame accounted for
    decoded_commands = st_.frames - 1
    assert decoded_commands == device.commands_applied + device.rx_seq.old + device.commands_rejected
    # every number skipped between accepted commands is counted lost (the HELLO had seq 1)
    assert device.rx_seq.lost == device.rx_seq.last - 1 - device.commands_applied - device.commands_rejected


@SETTINGS
@given(mangled_streams(joint_state))
def test_host_accepts_only_intact_device_frames_and_counts_the_rest(case):
    chunks, originals = case
    link = HostLink(transport=None, joints=4, clock=Clock())
    link.rx_seq.reset(1)
    accepted = []
    for chunk in chunks:
        accepted += link.receive(chunk)
    seqs = [m.seq for m in accepted]
    assert seqs == sorted(set(seqs))
    by_seq = {m.seq: m for m in originals}
    for m in accepted:
        assert m == by_seq[m.seq]
    stats = link.parser.stats
    assert stats.frames + stats.dropped == delimited_frames(chunks)
    assert stats.frames == len(accepted) + link.rx_seq.old + link.unexpected
    assert link.rx_seq.lost == link.rx_seq.last - 1 - len(accepted)


@SETTINGS
@given(st.binary(max_size=600))
def test_host_survives_random_bytes(data):
    link = HostLink(transport=None, joints=4, clock=Clock())
    link.rx_seq.reset(1)
    link.receive(data)
    link.counters()


@SETTINGS
@given(st.integers(0, 0xFFFFFFFF), st.lists(st.integers(-5, 5), min_size=1, max_size=30))
def test_sequence_filter_never_accepts_a_number_twice(start, steps):
    f = sp.SequenceFilter()
    f.reset(start)
    seen, seq = {start}, start
    for step in steps:
        seq = (seq + step) & 0xFFFFFFFF
        if f.accept(seq):
            assert seq not in seen
            seen.add(seq)


def test_a_command_with_a_valid_crc_but_wrong_length_is_not_executed():
    device = new_device()
    payload = struct.pack("<BIq3f", sp.COMMAND, 2, 0, 1.0, 1.0, 1.0)  # 3 joints for a 4-joint device
    device.receive(sp.cobs_encode(payload + struct.pack("<H", sp.crc16_ccitt_false(payload))) + b"\x00")
    assert device.commands_applied == 0 and device.commands_rejected == 1
