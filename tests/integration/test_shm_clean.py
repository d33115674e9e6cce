"""Shared memory of dead processes (issue 14.12: every killed process left its ~35 MB Fast DDS segment in /dev/shm).
`spray_core.ros.process.clean_shared_memory` (`fastdds shm clean`, run by the launcher at start and once per
test session) must be safe, a live process's segment survives and the process goes on working, and effective,
a SIGKILLed rclpy process's segment is removed. Each process's own segments are told apart by its
/proc/<pid>/maps (what it maps from /dev/shm), in a ROS domain of the test's own, so nobody else's are involved.

Run: scripts/run.sh python -m pytest tests/integration/test_shm_clean.py -q
"""

import io
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spray_core.ros.process import child_env, clean_shared_memory, find_fastdds, stop_process

NODE = """
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node(sys.argv[1])
pub = node.create_publisher(String, "/shm_probe", 10)
sub = node.create_subscription(String, "/shm_probe", lambda m: print("got", m.data, flush=True), 10)
print("up", flush=True)
i = 0
while True:
    pub.publish(String(data=str(i)))
    rclpy.spin_once(node, timeout_sec=0.1)
    i += 1
"""


def shm_files(pid: int) -> set[Path]:
    """The /dev/shm/fastrtps_* files a process maps (its segment, with the lock file beside it)."""
    out = set()
    for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
        parts = line.split(maxsplit=5)
        if len(parts) == 6 and parts[5].startswith("/dev/shm/fastrtps_"):
            out.add(Path(parts[5].replace(" (deleted)", "")))
    return out


def start(tmp_path, name, domain):
    script = tmp_path / "node.py"
    script.write_text(NODE)
    proc = subprocess.Popen(
        [sys.executable, str(script), name],
        env=child_env(domain, PYTHONUNBUFFERED=1),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout.readline().strip() == "up"
    end = time.monotonic() + 10
    segments: set[Path] = set()
    while time.monotonic() < end and not any(not p.name.startswith("fastrtps_port") for p in segments):
        time.sleep(0.1)
        segments = shm_files(proc.pid)
    segments = {p for p in segments if not p.name.startswith("fastrtps_port")}  # its data segment(s)
    assert segments, f"{name} maps no Fast DDS segment (is the SHM transport on? the shipped profile enables it)"
    return proc, segments


@pytest.mark.skipif(find_fastdds() is None, reason="no fastdds tool in this environment")
def test_clean_removes_a_killed_process_segment_and_keeps_a_live_one(tmp_path, ros_domains):
    live_domain, dead_domain = ros_domains(2)
    live, live_segments = start(tmp_path, "shm_live", live_domain)
    dead, dead_segments = start(tmp_path, "shm_dead", dead_domain)
    try:
        assert not live_segments & dead_segments
        dead.send_signal(signal.SIGKILL)
        dead.wait(timeout=5)
        assert all(p.exists() for p in dead_segments), "the segment is already gone (nothing to clean)"
        result = clean_shared_memory()
        assert result is not None and result.segments_cleaned >= 1, result
        assert not any(p.exists() for p in dead_segments), f"a dead process's segment survived: {dead_segments}"
        assert not any(Path(f"{p}_el").exists() for p in dead_segments)
        # safe: the live process's segment (and its lock file) is still there, and the process still works
        assert all(p.exists() for p in live_segments), f"a live process's segment was removed: {live_segments}"
        assert all(Path(f"{p}_el").exists() for p in live_segments)
        assert live.poll() is None
        before = live.stdout.readline()
        deadline = time.monotonic() + 5
        line = live.stdout.readline()
        assert line.startswith("got ") and before.startswith("got ") and time.monotonic() < deadline, line
    finally:
        stop_process(live)
        stop_process(dead)


def test_a_missing_fastdds_is_said_and_not_fatal(tmp_path, monkeypatch):
    import spray_core.ros.process as process
    import spray_launch.supervisor as supervisor
    from spray_launch.graph import build_graph

    said = []
    assert clean_shared_memory(command=[str(tmp_path / "no_fastdds")], log=said.append) is None
    assert said and "fastdds shm clean failed" in said[0]
    monkeypatch.setattr(process, "find_fastdds", lambda: None)
    said.clear()
    assert process.clean_shared_memory(log=said.append) is None and "fastdds not found" in said[0]
    # the launcher says so and goes on with the run
    (tmp_path / "done.py").write_text("print('ran', flush=True)\n")
    raw = {
        "settings": {"log_dir": str(tmp_path), "domain_id": 65, "stop_arm": "never"},
        "nodes": [
            {"name": "done", "program": str(tmp_path / "done.py"), "pass_ros_args": False, "exit_ends_run": True}
        ],
    }
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=tmp_path / "run")
    console = io.StringIO()
    monkeypatch.setattr(supervisor, "clean_shared_memory", process.clean_shared_memory)
    result = supervisor.Supervisor(g, tmp_path / "run", console=console).run()
    out = console.getvalue()
    assert "WARNING: fastdds not found" in out and "[done] ran" in out and result.code == 0, out
