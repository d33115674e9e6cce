"""The reference device (spray_arm_driver.serial_device) and the host's link (serial_host.HostLink) against each
other, in memory on a simulated clock (the firmware's rules: handshake, commands applied and answered, the 50 ms
watchdog, acceleration and joint limits, old sequence numbers dropped), then once over a real pty pair with
pyserial (the program `serial_device`'s I/O loop)."""

import os
import struct
import threading
from dataclasses import astuple

import numpy as np
import pytest
import serial

from spray_arm_driver import serial_protocol as sp
from spray_arm_driver.serial_device import (
    ForwardedMotors,
    ReferenceDevice,
    SimulatedMotors,
    causal_time,
    default_limits,
    open_pty,
    run_device,
)
from spray_arm_driver.serial_host import HostLink, LinkError


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class Wire:
    """Host transport in memory: what the host writes reaches the device at once, the device's answers queue."""

    def __init__(self, device, clock, drop=None):
        self.device, self.clock, self.buf, self.drop = device, clock, bytearray(), drop
        self.written = []

    def write(self, data):
        self.written.append(bytes(data))
        if self.drop is None or not self.drop(data):
            self.buf += self.device.receive(data)

    def tick(self):
        self.buf += self.device.tick()

    def read(self, n):
        self.clock.t += 0.001  # reading waits a little (the handshake loop advances)
        self.buf += self.device.tick()
        out, self.buf[:] = bytes(self.buf), b""
        return out


def make(version=sp.PROTOCOL_VERSION, joints=4, limits=None):
    clock = Clock()
    limits = limits or default_limits()
    motors = SimulatedMotors(limits)
    device = ReferenceDevice(motors, limits, watchdog_s=0.05, state_rate_hz=100, clock=clock, version=version)
    wire = Wire(device, clock)
    return clock, motors, device, wire, HostLink(wire, joints, clock=clock)


def test_handshake_then_a_command_is_applied_and_answered():
    clock, motors, device, wire, link = make()
    ack = link.handshake(timeout=0.5)
    assert ack.joints == 4 and ack.watchdog_ms == 50
    assert np.allclose([astuple(x) for x in ack.limits], [astuple(x) for x in default_limits()], atol=1e-6)
    seq = link.send_command(123, [0.5, 0.0, 0.0, -0.5])
    link.receive(wire.read(1 << 16))
    assert device.last_command_seq == seq and device.last_stamp_ns == 123
    assert link.last_state.last_command_seq == seq
    assert len(link.rtt) == 1
    c = link.counters()
    assert c["rx_crc_errors"] == c["rx_old_seq"] == c["rx_lost"] == 0 and c["device_commands_applied"] == 0
    assert device.commands_applied == 1


def test_no_answer_version_and_joint_count_mismatch_are_clear_errors():
    clock, motors, device, wire, link = make()
    wire.drop = lambda data: True  # nobody on the line
    with pytest.raises(LinkError, match="no HELLO_ACK"):
        link.handshake(timeout=0.05)
    _, _, device, _, link = make(version=2)
    with pytest.raises(LinkError, match="version mismatch: host speaks 1, device 2"):
        link.handshake(timeout=0.5)
    assert not device.session
    _, _, _, _, link = make(joints=3)
    with pytest.raises(LinkError, match="joint count mismatch: the device has 4 joints, the driver 3"):
        link.handshake(timeout=0.5)


def test_motors_ramp_within_qdd_max_stop_at_limits_and_the_watchdog_stops_them():
    clock, motors, device, wire, link = make()
    link.handshake(timeout=0.5)
    lim = default_limits()
    link.send_command(1, [1.0, 0.0, 0.0, 0.0])
    clock.t += 0.01
    wire.tick()
    assert motors.qd[0] == pytest.approx(lim[0].qdd_max * 0.01)  # 6 rad/s^2 x 10 ms
    for _ in range(4):  # commands every 40 ms: under the watchdog
        clock.t += 0.04
        link.send_command(1, [1.0, 0.0, 0.0, 0.0])
        wire.tick()
    assert device.state == sp.STATE_RUNNING and motors.qd[0] == pytest.approx(1.0)
    clock.t += 0.051
    wire.tick()
    assert device.state == sp.STATE_WATCHDOG and device.watchdog_trips == 1
    link.receive(wire.read(1 << 16))
    assert link.status.state == sp.STATE_WATCHDOG and link.last_state.flags & sp.FLAG_WATCHDOG
    for _ in range(100):
        clock.t += 0.01
        wire.tick()
    assert motors.qd[0] == 0.0
    # the next command resumes; driven into its limit the joint stops there
    for _ in range(400):
        clock.t += 0.01
        link.send_command(1, [lim[0].qd_max * 10, 0.0, 0.0, 0.0])
    assert device.state == sp.STATE_RUNNING
    assert motors.q[0] == lim[0].q_max and motors.qd[0] == 0.0 and motors.at_limit[0]
    link.receive(wire.read(1 << 16))
    assert link.last_state.flags & sp.FLAG_LIMIT


def test_heartbeats_do_not_feed_the_watchdog():
    clock, motors, device, wire, link = make()
    link.handshake(timeout=0.5)
    link.send_command(1, [0.5, 0.0, 0.0, 0.0])
    for _ in range(10):
        clock.t += 0.01
        link.heartbeat()
        wire.tick()
    assert device.state == sp.STATE_WATCHDOG


def test_replayed_and_corrupt_commands_are_not_applied_and_counted():
    clock, motors, device, wire, link = make()
    link.handshake(timeout=0.5)
    link.send_command(1, [0.1, 0.0, 0.0, 0.0])
    first = wire.written[-1]
    link.send_command(2, [0.2, 0.0, 0.0, 0.0])
    device.receive(first)  # replay
    bad = bytearray(sp.encode_frame(sp.Command(seq=link.tx_seq + 1, stamp_ns=3, velocities=(0.3, 0, 0, 0))))
    bad[8] = 0x55 if bad[8] != 0x55 else 0x56  # one byte wrong (not a 0x00: that would split the frame)
    device.receive(bytes(bad))
    nan = sp.encode_frame(sp.Command(seq=link.tx_seq + 2, stamp_ns=4, velocities=(float("nan"), 0, 0, 0)))
    out = device.receive(nan)
    assert device.commands_applied == 2 and device.last_stamp_ns == 2
    assert device.rx_seq.old == 1 and device.parser.stats.crc_errors + device.parser.stats.framing_errors == 1
    assert device.commands_rejected == 1 and any(isinstance(m, sp.Error) for m in sp.FrameParser().feed(out))


def test_a_command_before_hello_is_refused():
    clock, motors, device, wire, link = make()
    out = device.receive(sp.encode_frame(sp.Command(seq=1, stamp_ns=1, velocities=(1.0, 0, 0, 0))))
    errors = [m for m in sp.FrameParser().feed(out) if isinstance(m, sp.Error)]
    assert errors and errors[0].code == sp.ERR_NO_SESSION and device.commands_applied == 0


def test_host_drops_old_device_frames_and_counts_gaps():
    clock, motors, device, wire, link = make()
    link.handshake(timeout=0.5)
    frames = [device.joint_state_frame(clock.t) for _ in range(4)]
    link.receive(frames[0] + frames[2])  # frames[1] lost
    link.receive(frames[1] + frames[2])  # late and replayed
    link.receive(frames[3])
    assert link.rx_seq.lost == 1 and link.rx_seq.old == 2


def test_over_a_pty_with_pyserial():
    limits = default_limits()
    device = ReferenceDevice(SimulatedMotors(limits), limits)
    fd, path = open_pty()
    stop = threading.Event()
    thread = threading.Thread(target=run_device, args=(fd, device, stop.is_set), daemon=True)
    thread.start()
    port = serial.Serial(path, 115200, timeout=0.02)
    try:
        link = HostLink(port, 4)
        link.handshake(timeout=2.0)
        link.start_reader()
        for i in range(20):
            link.send_command(i + 1, [0.1, 0.0, 0.0, 0.0])
            threading.Event().wait(0.01)
        threading.Event().wait(0.1)
        link.stop()
        c = link.counters()
        assert device.commands_applied == 20 and len(link.rtt) >= 15
        assert c["rx_crc_errors"] == c["rx_framing_errors"] == c["rx_old_seq"] == c["rx_lost"] == 0
    finally:
        stop.set()
        thread.join(2.0)
        port.close()
        os.close(fd)


def test_status_layout():
    msg = sp.Status(seq=1, state=1, watchdog_ms=50, counters=tuple(range(9)))
    assert len(sp.encode_payload(msg)) == 5 + 39
    assert struct.calcsize("<BH9I") == 39
    assert np.isfinite(default_limits()[0].qd_max)


def test_forwarded_motors_hardware_in_the_loop():
    """The bridge's motors: the applied command goes out with its stamp (clamped to qd_max, no push past a limit),
    the measured joints come back; the session's stop before any command forwards nothing."""
    sent = []
    limits = default_limits()
    motors = ForwardedMotors(limits, lambda stamp, v: sent.append((stamp, v.copy())))
    clock = Clock()
    device = ReferenceDevice(motors, limits, clock=clock)
    wire = Wire(device, clock)
    link = HostLink(wire, 4, clock=clock)
    link.handshake(timeout=0.5)
    assert sent == [] and motors.state(clock.t) is None
    q = np.array([lim.q_max for lim in limits])  # every joint at its upper limit
    motors.set_state(q, None)
    link.send_command(0, [5.0, -1.0, 0.0, 0.0])  # a stamp of 0 is a real command (the first lockstep frame)
    assert sent[-1][0] == 0 and sent[-1][1] == pytest.approx([0.0, -1.0, 0.0, 0.0])
    motors.set_state(np.zeros(4), np.zeros(4))
    link.send_command(7, [5.0, -1.0, 0.0, 0.0])
    assert sent[-1][0] == 7 and sent[-1][1] == pytest.approx([limits[0].qd_max, -1.0, 0.0, 0.0])
    link.receive(wire.read(1 << 16))
    assert link.last_state.positions == (0.0, 0.0, 0.0, 0.0)
    clock.t += 0.06
    wire.tick()
    assert sent[-1][0] == 7 and not sent[-1][1].any() and motors.stops == 1  # the watchdog's stop, last stamp


def test_serial_device_yaml_lists_exactly_its_settings():
    from pathlib import Path

    from spray_arm_driver.config import DriverNodeConfig, SerialDeviceConfig
    from spray_core.config import describe, from_values, params_file_values

    share = Path(__file__).resolve().parents[2] / "src" / "spray_arm_driver" / "config"
    values = params_file_values(share / "serial_device.yaml", "serial_device")
    assert set(values) == {s.name for s in describe(SerialDeviceConfig)}
    from_values(SerialDeviceConfig, values)
    driver = params_file_values(share / "driver.yaml", "velocity_driver")
    cfg = from_values(DriverNodeConfig, driver, ignore=("use_sim_time",))
    assert cfg.serial.port == "/dev/ttyACM0" and cfg.backend == "sim"


def test_causal_time_follows_stamps_ahead_of_a_lagging_clock_but_boundedly():
    assert causal_time(1_000_000_000, 0) == 1.0
    assert causal_time(1_000_000_000, 1_066_000_000) == pytest.approx(1.066)  # /clock a frame or two behind
    assert causal_time(1_000_000_000, 10**18) == pytest.approx(1.2)  # a bogus stamp: at most 0.2 s ahead
