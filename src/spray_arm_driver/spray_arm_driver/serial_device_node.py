"""The arm controller in the loop (console script `serial_device_hil`): the reference firmware
(`serial_device.ReferenceDevice`) on a pty, its motors the simulator's arm (`serial_device.ForwardedMotors`).

The driver's `serial` backend opens the pty through the symlink `link` (its `serial.port`) and talks
docs/SERIAL_PROTOCOL.md to it as to the real controller. Each command the firmware applies goes to the simulator
as sensor_msgs/JointState on /arm/joint_velocity_cmd (ACTIVE_JOINTS, velocity, header.stamp = the command frame's
stamp_ns, so the lockstep acknowledgement and the latency model work as with the `sim` backend); the simulator's
/joint_states are what the firmware reports in its JOINT_STATE frames. /joint_states keeps one publisher, the
simulator. The firmware's clock is this node's (sim time in lockstep: the watchdog does not trip while the
simulator waits for the graph); its JOINT_STATE and STATUS streams are paced by the wall clock, so the line stays
alive while sim time stands still. The pty is served by a thread; the node only converts messages.
"""

from __future__ import annotations

import os
import sys
import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import setting_names
from spray_core.errors import InvalidInputError
from spray_core.ros import qos, topics
from spray_core.ros.conversions import JointStateReader, ns_to_stamp
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import check_unknown_parameters, declare_config

from .config import SerialDeviceConfig
from .serial_device import ForwardedMotors, ReferenceDevice, causal_time, default_limits, open_pty, run_device

NODE_NAME = "serial_device"


class SerialDeviceNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config = cfg = declare_config(self, SerialDeviceConfig)
        self.diag = DiagnosticsReporter(self, "device", hardware_id=cfg.link, min_interval=1.0)
        check_unknown_parameters(self, setting_names(SerialDeviceConfig), diagnostics=self.diag)
        self.reader = JointStateReader(ACTIVE_JOINTS)
        self.cmd_pub = self.create_publisher(JointState, topics.JOINT_VELOCITY_CMD, qos.COMMAND_QOS)
        limits = default_limits()
        self.motors = ForwardedMotors(limits, self._forward)
        # The firmware's time is the node's (sim time in lockstep), never behind the stamp of a command it has
        # received: this node's /clock may lag a frame or two behind the simulator's (measured: commands arriving
        # "100 ms" apart by it, 33 ms by their stamps), which alone would trip the watchdog. The line's pacing is
        # the wall clock.
        self.device = ReferenceDevice(
            self.motors,
            limits,
            cfg.watchdog,
            cfg.state_rate,
            clock=self._device_time,
            pace_clock=time.monotonic,
        )
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_state, qos.SENSOR_QOS)
        self.fd, self.pty = open_pty(cfg.link)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="serial device", daemon=True)
        self._thread.start()
        self.create_timer(1.0, self._report)
        self.get_logger().info(f"arm controller in the loop on {self.pty} (link {cfg.link}), motors: the simulator")

    def _device_time(self) -> float:
        device = getattr(self, "device", None)  # (called once while the device is being built)
        return causal_time(self.get_clock().now().nanoseconds, device.last_stamp_ns if device is not None else 0)

    def _serve(self) -> None:
        try:
            run_device(self.fd, self.device, self._stop.is_set)
        except Exception as exc:  # noqa: BLE001 - said on /diagnostics; the node stays up to report it
            self.diag.error(f"device loop failed: {type(exc).__name__}: {exc}")

    def _forward(self, stamp_ns: int, velocities) -> None:
        msg = JointState()
        msg.header.stamp = ns_to_stamp(max(stamp_ns, 0))
        msg.name = list(ACTIVE_JOINTS)
        msg.velocity = [float(v) for v in velocities]
        self.cmd_pub.publish(msg)

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            q, qd = self.reader.read(msg)
        except InvalidInputError as exc:
            self.diag.error(f"joint state rejected: {exc}", topic=topics.JOINT_STATES)
            return
        self.motors.set_state(q, qd)

    def _values(self) -> dict:
        d, st = self.device, self.device.parser.stats
        return dict(
            state=d.state,
            commands_applied=d.commands_applied,
            commands_rejected=d.commands_rejected,
            forwarded=self.motors.forwarded,
            watchdog_trips=d.watchdog_trips,
            watchdog_stops_forwarded=self.motors.stops,
            max_command_gap_ms=d.max_command_gap * 1e3,
            rx_crc_errors=st.crc_errors,
            rx_framing_errors=st.framing_errors,
            rx_bad_frames=st.bad_frames,
            rx_old_seq=d.rx_seq.old,
            rx_lost=d.rx_seq.lost,
        )

    def _report(self) -> None:
        d, st, values = self.device, self.device.parser.stats, self._values()
        if st.dropped or d.rx_seq.old or d.rx_seq.lost:
            self.diag.warn("frames lost or dropped", **values)
        else:
            self.diag.ok("session" if d.session else "waiting for HELLO", **values)

    def on_shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._report()
        summary = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in self._values().items())
        self.get_logger().info(f"device stopped: {summary}")
        if os.path.islink(self.config.link):
            os.unlink(self.config.link)
        os.close(self.fd)


def main(args=None) -> int:
    return spin_node(SerialDeviceNode, args, executor_kind="single_threaded", config=SerialDeviceConfig)


if __name__ == "__main__":
    sys.exit(main())
