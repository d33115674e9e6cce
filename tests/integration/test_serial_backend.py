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
    assert "backend 'serial'" in control and "device protocol 1, 4 joints, watchdog 150 ms" in control, control
    device_log = (run_dir / "logs" / "serial_device.log").read_text()
    m = re.search(r"device stopped: (.*)", device_log)
    assert m, device_log
    figures = {k: float(v) for k, v in re.findall(r"(\w+) ([-\d.e+]+)", m.group(1))}
    # every frame's command went through the firmware to the simulator; nothing lost on the line, no watchdog stop
    assert figures["commands_applied"] >= status["hand_frames"], (figures, status)
    assert figures["forwarded"] == figures["commands_applied"], figures
    for key in ("commands_rejected", "rx_crc_errors", "rx_framing_errors", "rx_bad_frames", "rx_old_seq", "rx_lost"):
        assert figures[key] == 0, (key, figures)
    assert figures["watchdog_trips"] == 0, figures  # (its watchdog: 150 ms of sim time in this graph, see there)
