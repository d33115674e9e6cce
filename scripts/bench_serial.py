#!/usr/bin/env python3
"""Command round trip over the serial link (docs/SERIAL_PROTOCOL.md): a COMMAND frame out -> the device's
JOINT_STATE frame that reports it applied (its `last_command_seq`), at 115200 bit/s and 1 Mbit/s.

The device is the reference firmware (`serial_device`, simulated motors) in its own process on one end of a
pseudo-terminal; the host is the driver's `HostLink` (the serial backend's core) through pyserial on the other.
A pty ignores the baud rate (bytes pass at memory speed), so two figures are printed per rate:

* measured: the round trip over the pty (host write -> the device's process parses, applies, answers -> the
  host's reader thread has the frame): the software and scheduling part;
* modelled line: measured + the frames' time on an 8N1 UART, bytes x 10 bits / baud (COMMAND out + JOINT_STATE
  back); p99 adds one more JOINT_STATE (the answer may queue behind a streamed state frame on a real line).

    scripts/run.sh python scripts/bench_serial.py [--commands 500] [--rate 100] [--state-rate 100]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import serial

from spray_arm_driver import serial_protocol as sp
from spray_arm_driver.serial_host import HostLink

BAUDS = (115200, 1000000)


def frame_bytes() -> tuple[int, int]:
    cmd = sp.encode_frame(sp.Command(seq=1, stamp_ns=10**18, velocities=(0.5, -0.5, 0.25, 1.0)))
    state = sp.encode_frame(
        sp.JointStateFrame(
            seq=1, device_time_us=10**9, last_command_seq=1, flags=0, positions=(0.1,) * 4, velocities=(0.2,) * 4
        )
    )
    return len(cmd), len(state)


def start_device(link: str, state_rate: int) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spray_arm_driver.serial_device", "--link", link, "--state-rate", str(state_rate)],
        stdout=subprocess.PIPE,
        text=True,
    )
    proc.stdout.readline()  # the pty's path: the link exists now
    return proc


def measure(link: str, baud: int, commands: int, rate: float) -> tuple[np.ndarray, dict]:
    port = serial.Serial(link, baudrate=baud, timeout=0.01)
    try:
        host = HostLink(port, 4)
        host.handshake(timeout=2.0)
        host.start_reader()
        period = 1.0 / rate
        t_next = time.monotonic()
        for i in range(commands):
            t_next += period
            v = 0.2 * np.sin(0.05 * i) * np.ones(4)
            host.send_command(i + 1, v)
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.1)
        host.stop()
        return np.array(host.rtt), host.counters()
    finally:
        port.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commands", type=int, default=500, help="commands per baud rate")
    ap.add_argument("--rate", type=float, default=100.0, help="Hz of the commands (the driver's control rate)")
    ap.add_argument("--state-rate", type=int, default=100, help="Hz of the device's JOINT_STATE stream")
    args = ap.parse_args(argv)
    cmd_b, state_b = frame_bytes()
    print(f"frames: COMMAND {cmd_b} B, JOINT_STATE {state_b} B on the wire (4 joints); a pty ignores the baud rate")
    print(
        f"{args.commands} commands at {args.rate:g} Hz, device stream {args.state_rate} Hz, device in its own process"
    )
    with tempfile.TemporaryDirectory() as tmp:
        link = os.path.join(tmp, "arm_serial")
        device = start_device(link, args.state_rate)
        try:
            measure(link, BAUDS[0], min(100, args.commands), args.rate)  # warm-up (imports, caches), discarded
            print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
            for baud in BAUDS:
                rtt, c = measure(link, baud, args.commands, args.rate)
                wire = sp.wire_time_s(cmd_b + state_b, baud)
                queue = sp.wire_time_s(state_b, baud)
                # an answer restarts the stream's period: JOINT_STATE at max(rates), STATUS 10 Hz (48 B)
                up = max(args.state_rate, args.rate) * state_b + 10 * 48
                med, p99 = np.median(rtt) * 1e3, np.percentile(rtt, 99) * 1e3
                lost = sum(
                    c[k] for k in ("rx_crc_errors", "rx_framing_errors", "rx_bad_frames", "rx_old_seq", "rx_lost")
                )
                print(
                    f"{baud:>8} bit/s: measured over the pty median {med:.3f} ms, p99 {p99:.3f} ms "
                    f"({len(rtt)} answered, {c['commands_unanswered']} unanswered, {lost} frames lost); "
                    f"wire {wire * 1e3:.3f} ms -> modelled line median {med + wire * 1e3:.3f} ms, "
                    f"p99 {p99 + (wire + queue) * 1e3:.3f} ms; line load device->host {100 * up * 10 / baud:.0f} %, "
                    f"host->device {100 * args.rate * cmd_b * 10 / baud:.0f} %"
                )
        finally:
            device.terminate()
            device.wait(timeout=5.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
