"""The driver's `serial` backend as processes: refusing to start without a device (no port; a pty nobody answers
on), and the whole spray run through the serial path (`--set arm_backend=serial`: driver -> COMMAND frames on a
pty -> the reference firmware `serial_device_hil` -> the simulator's arm, its joint states back in JOINT_STATE
frames), 2 leaves in lockstep.

Run: scripts/run.sh python -m pytest tests/integration/test_serial_backend.py -q   (~1 min)
"""

import os
import re
import subprocess
import sys
import time

from spray_arm_driver.serial_device import open_pty
from spray_core.ros.process import child_env, stop_process

sys.path.insert(0, os.path.dirname(__file__))
from test_spray_run import assert_safe, spray_run  # noqa: E402 - the main job's runner and safety checks


def run_driver(domain, *params, timeout=30.0):
    args = [sys.executable, "-m", "spray_arm_driver.driver_node", "--ros-args", "-p", "backend:=serial"]
    for p in params:
        args += ["-p", p]
    proc = subprocess.Popen(args, env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop_process(proc)
        raise
    return proc.returncode, out


def test_the_driver_refuses_to_start_without_a_device(ros_domain, tmp_path):
    code, out = run_driver(ros_domain, f"serial.port:={tmp_path}/none", "serial.open_timeout:=0.3")
    assert code == 2, out
    assert "serial port" in out and "does not exist" in out and "serial.open_timeout" in out, out
    fd, path = open_pty()  # a line with nobody answering on it
    try:
        code, out = run_driver(ros_domain, f"serial.port:={path}", "serial.handshake_timeout:=0.3")
    finally:
        os.close(fd)
    assert code == 2, out
    assert "no HELLO_ACK from the device within 0.3 s" in out, out


def test_lockstep_two_leaves_spray_through_the_serial_device(ros_domain, tmp_path):
    code, text, results, run_dir = spray_run(tmp_path, ros_domain, "--leaves", "2", "--set", "arm_backend=serial")
    assert code == 0, text
    assert results is not None and results["complete"], text
    assert results["summary"]["sprayed"] == 2, text
    assert_safe(results, text)
    status = results["simulator_status"]
    assert status["lockstep_timeouts"] == 0, status
    control = (run_dir / "logs" / "control.log").read_text()
    assert "backend 'serial'" in control and "device protocol 1, 4 joints, watchdog 50 ms" in control, control
    device_log = (run_dir / "logs" / "serial_device.log").read_text()
    m = re.search(r"device stopped: (.*)", device_log)
    assert m, device_log
    figures = {k: float(v) for k, v in re.findall(r"(\w+) ([-\d.e+]+)", m.group(1))}
    # every frame's command went through the firmware to the simulator; nothing lost on the line, no watchdog stop
    assert figures["commands_applied"] >= status["hand_frames"], (figures, status)
    assert figures["forwarded"] == figures["commands_applied"], figures
    for key in ("commands_rejected", "rx_crc_errors", "rx_framing_errors", "rx_bad_frames", "rx_old_seq", "rx_lost"):
        assert figures[key] == 0, (key, figures)
    assert figures["watchdog_trips"] == 0, figures


def test_realtime_driver_on_the_reference_device_publishes_its_joint_states_and_reports_losses(ros_domain, tmp_path):
    """A real arm's setup: the driver alone with `serial.publish_joint_states` (its /joint_states are the device's),
    the device program with simulated motors on a noisy line (a byte flipped in every 5th frame it sends). Twists
    move the device's joints; the losses are on /diagnostics ("velocity_driver: serial link", WARN, counted)."""
    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from spray_core.arm_model import CAMERA_FRAME
    from spray_core.ros import qos, topics
    from spray_core.ros.conversions import array_to_twist_stamped, ns_to_stamp

    link = str(tmp_path / "arm_serial")
    device = subprocess.Popen(
        [sys.executable, "-m", "spray_arm_driver.serial_device", "--link", link, "--corrupt-every", "5"],
        env=child_env(ros_domain),
        stdout=subprocess.PIPE,
        text=True,
    )
    device.stdout.readline()
    driver = subprocess.Popen(
        [sys.executable, "-m", "spray_arm_driver.driver_node", "--ros-args", "-p", "backend:=serial"]
        + ["-p", f"serial.port:={link}", "-p", "command_timeout:=0.2", "-p", "max_twist_age:=0.2"],
        env=child_env(ros_domain),
        stdout=open(tmp_path / "driver.log", "w"),
        stderr=subprocess.STDOUT,
    )
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node("serial_test", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    states, links = [], []
    node.create_subscription(JointState, topics.ROOT.JOINT_STATES, states.append, qos.SENSOR_QOS)
    node.create_subscription(
        DiagnosticArray,
        topics.DIAGNOSTICS,
        lambda m: links.extend(s for s in m.status if s.name == "velocity_driver: serial link"),
        qos.EVENT_QOS,
    )
    pub = node.create_publisher(TwistStamped, topics.ROOT.TWIST_CMD, qos.COMMAND_QOS)

    def twist():
        stamp = time.time_ns() - 5_000_000
        pub.publish(array_to_twist_stamped(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3]), ns_to_stamp(stamp), CAMERA_FRAME))

    node.create_timer(1.0 / 30.0, twist)
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not (len(states) > 200 and links):
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        assert len(states) > 200, (tmp_path / "driver.log").read_text()
        first, last = np.array(states[0].position), np.array(states[-1].position)
        assert np.abs(last - first).max() > 0.05, (first, last)  # the device's motors followed the twists
        values = {kv.key: kv.value for kv in links[-1].values}
        dropped = sum(int(values[k]) for k in ("rx_crc_errors", "rx_framing_errors", "rx_bad_frames"))
        lost = int(values["rx_lost"])
        assert dropped > 0 and lost >= dropped * 0.5, values  # a dropped frame leaves its seq missing
        assert links[-1].level in (b"\x01", 1) and "lost or dropped" in links[-1].message, links[-1]
        assert int(values["device_commands_applied"]) > 30, values
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        assert stop_process(driver, timeout=10.0) == 0
        stop_process(device)
    assert "device stopped: commands_applied" in device.stdout.read()
