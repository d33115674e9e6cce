"""The `serial` backend: the driver's commands to the arm controller (DSP/microcontroller) over a serial line.

The protocol is docs/SERIAL_PROTOCOL.md; the host's logic is `serial_host.HostLink` (no rclpy), this is its node
shell. At start it waits up to `serial.open_timeout` for the port to appear, opens it (pyserial, 8N1,
`serial.baud`) and shakes hands (`serial.handshake_timeout`): no answer, another protocol version or another joint
count refuses the driver's start with the reason. Then every command goes out as a COMMAND frame (ACTIVE_JOINTS
order, the twist's stamp), a reader thread takes the device's JOINT_STATE, STATUS and ERROR frames (and sends the
HEARTBEATs), and every loss, by cause and direction, is on /diagnostics (component "serial link", 2 Hz): frames
with a bad CRC or framing, old/replayed or missing sequence numbers, commands the device never reported applied,
the device's own counters (its watchdog trips among them), the command round trip. A device silent for
`serial.state_timeout` is an ERROR. With `serial.publish_joint_states` the device's joint states are published
on /joint_states (a real arm; off in hardware-in-the-loop runs, where the simulator publishes them).
"""

from __future__ import annotations

import os
import time

import numpy as np
import serial
from sensor_msgs.msg import JointState

from spray_core.arm_model import ACTIVE_JOINTS, Q_MAX, Q_MIN, QD_MAX
from spray_core.ros import qos, topics
from spray_core.ros.diagnostics import ERROR, OK, WARN, DiagnosticsReporter

from . import serial_protocol as sp
from .backend import JointVelocityBackend
from .serial_host import HostLink, LinkError

REPORT_PERIOD_S = 0.5


def open_port(port: str, baud: int, timeout: float, read_timeout: float = 0.02) -> serial.Serial:
    """pyserial's port once it exists and opens (a pty's symlink may appear after us); LinkError after timeout."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            if os.path.exists(port):
                return serial.Serial(port, baudrate=baud, timeout=read_timeout, write_timeout=1.0, exclusive=True)
            why = "does not exist"
        except (serial.SerialException, OSError) as exc:
            why = str(exc)
        if time.monotonic() >= deadline:
            raise LinkError(f"serial port {port!r} {why} (waited {timeout:g} s: serial.port / serial.open_timeout)")
        time.sleep(0.05)


def limit_mismatches(ack: sp.HelloAck) -> list[str]:
    """Where the driver's joint limits lie outside the device's (the device then clamps or stops the joint)."""
    out = []
    for name, lim, lo, hi, vmax in zip(ACTIVE_JOINTS, ack.limits, Q_MIN, Q_MAX, QD_MAX, strict=True):
        if lo < lim.q_min - 1e-4 or hi > lim.q_max + 1e-4:
            out.append(f"{name}: range [{lo:.3f}, {hi:.3f}] outside the device's [{lim.q_min:.3f}, {lim.q_max:.3f}]")
        if vmax > lim.qd_max + 1e-4:
            out.append(f"{name}: speed {vmax:.3f} above the device's {lim.qd_max:.3f} rad/s")
    return out


class SerialBackend(JointVelocityBackend):
    name = "serial"

    def __init__(self, node):
        cfg = node.config.serial
        self.node = node
        self.cfg = cfg
        self.diag = DiagnosticsReporter(node, "serial link", hardware_id=cfg.port, min_interval=1.0)
        try:
            self.port = open_port(cfg.port, cfg.baud, cfg.open_timeout)
            self.link = HostLink(self.port, len(ACTIVE_JOINTS), heartbeat_period=cfg.heartbeat_period)
            self.ack = self.link.handshake(cfg.handshake_timeout, cfg.hello_interval)
        except LinkError as exc:
            self.diag.error(f"serial backend: {exc}", port=cfg.port)
            node.get_logger().error(f"serial backend: {exc}")
            if getattr(self, "port", None) is not None:
                self.port.close()
            raise
        self.mismatches = limit_mismatches(self.ack)
        self.joint_state_publisher = None
        if cfg.publish_joint_states:
            self.joint_state_publisher = node.create_publisher(JointState, topics.JOINT_STATES, qos.SENSOR_QOS)
        self.link.start_reader(on_state=self._on_state if self.joint_state_publisher is not None else None)
        self.timer = node.create_timer(REPORT_PERIOD_S, self.report)
        self.sent = 0
        node.get_logger().info(
            f"serial backend: {cfg.port} at {cfg.baud} bit/s, device protocol {self.ack.version}, "
            f"{self.ack.joints} joints, watchdog {self.ack.watchdog_ms} ms, state stream {self.ack.state_rate_hz} Hz"
        )
        for m in self.mismatches:
            node.get_logger().warning(f"serial backend: joint limits: {m}")

    def send(self, stamp_ns: int, joint_names, velocities) -> None:
        if tuple(joint_names) != ACTIVE_JOINTS:
            raise ValueError(f"serial backend: joints {tuple(joint_names)}, expected {ACTIVE_JOINTS}")
        try:
            self.link.send_command(max(int(stamp_ns), 0), np.asarray(velocities, dtype=float))
        except (serial.SerialException, OSError) as exc:
            self.link.write_errors += 1
            self.diag.error(f"serial write failed: {exc}", port=self.cfg.port, write_errors=self.link.write_errors)
            return
        self.sent += 1

    def _on_state(self, frame: sp.JointStateFrame, _now: float) -> None:
        msg = JointState()  # from the reader thread: rclpy's publish is thread safe
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = list(ACTIVE_JOINTS)
        msg.position = [float(v) for v in frame.positions]
        msg.velocity = [float(v) for v in frame.velocities]
        self.joint_state_publisher.publish(msg)

    def report(self) -> None:
        """The link on /diagnostics: ERROR when silent or a reader failure, WARN on losses, else OK."""
        c = self.link.counters()
        values = dict(port=self.cfg.port, baud=self.cfg.baud, **c)
        silence = self.link.silence()
        losses = sum(c.get(k, 0) for k in ("rx_crc_errors", "rx_framing_errors", "rx_bad_frames", "rx_old_seq"))
        losses += c["rx_lost"] + c.get("device_rx_crc_errors", 0) + c.get("device_rx_framing_errors", 0)
        losses += c.get("device_rx_old_seq", 0) + c.get("device_rx_lost", 0) + c.get("device_rx_bad_frames", 0)
        if self.link.reader_error:
            self.diag.report(ERROR, f"serial link failed: {self.link.reader_error}", **values)
        elif silence > self.cfg.state_timeout:
            self.diag.report(ERROR, f"device silent for {silence:.3f} s (serial.state_timeout)", **values)
        elif self.link.last_error is not None:
            e = self.link.last_error
            self.diag.report(WARN, f"device error {e.code} about frame {e.about_seq}: {e.text}", **values)
        elif losses or self.mismatches:
            why = f"{losses} frames lost or dropped" if losses else "; ".join(self.mismatches)
            self.diag.report(WARN, why, **values)
        else:
            self.diag.report(OK, "link up", **values)

    def close(self) -> None:
        self.report()
        self.link.stop()
        self.port.close()
