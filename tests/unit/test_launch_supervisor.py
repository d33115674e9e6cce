"""spray_launch.supervisor with plain (non-ROS) child programs: the end-of-run policies (exit_ends_run, required,
not required), when the arm-stop command runs, logs and the run directory. The ROS side (the real stop helper,
rclpy children, signals to the launcher) is in tests/integration/test_launch.py.

Run: scripts/run.sh python -m pytest tests/unit/test_launch_supervisor.py -q
"""

import datetime
import io
import os
import re
import signal
import time

import pytest

from spray_launch.graph import LaunchError, build_graph
from spray_launch.supervisor import Supervisor, exit_description, make_run_dir


def program(tmp_path, name, body):
    path = tmp_path / f"{name}.py"
    path.write_text("import sys, time\n" + body)
    return str(path)


FAKE_GUARD = """import signal, sys
stops = {signal.SIGUSR1, signal.SIGINT, signal.SIGTERM}
signal.pthread_sigmask(signal.SIG_BLOCK, stops)  # as spray_arm_driver.arm_guard: taken with sigwaitinfo
print("arm guard ready", flush=True)
while signal.sigwaitinfo(stops).si_signo == signal.SIGUSR1:
    open(sys.argv[1], "a").write("stop\\n")
    print("arm guard: stop sent: fake", flush=True)
"""


def supervise(tmp_path, nodes, guard=True, **settings):
    """Run a graph of plain programs (plus a fake arm guard that counts its triggers in a marker file)."""
    marker = tmp_path / "stopped"
    guard_nodes = []
    if guard:
        guard_nodes = [
            {
                "name": "arm_guard",
                "program": program(tmp_path, "guard", FAKE_GUARD),
                "args": [str(marker)],
                "required": False,
                "quiet": True,
            }
        ]
    raw = {
        "settings": {"log_dir": str(tmp_path), "shutdown_timeout": 1.0, "domain_id": 65, **settings},
        "nodes": [{"pass_ros_args": False, **n} for n in guard_nodes + nodes],
    }
    run_dir = tmp_path / "run"
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=run_dir)
    console = io.StringIO()
    sup = Supervisor(g, run_dir, console=console)
    result = sup.run()
    stops = marker.read_text().count("stop") if marker.exists() else 0
    return result, console.getvalue(), stops


def test_exit_ends_run_node_finishing_ends_the_run_normally(tmp_path):
    done = program(tmp_path, "done", "print('row done', flush=True)\ntime.sleep(0.3)\n")
    idle = program(tmp_path, "idle", "print('idle up', flush=True)\ntime.sleep(60)\n")
    result, out, stops = supervise(
        tmp_path, [{"name": "sim", "program": done, "exit_ends_run": True}, {"name": "other", "program": idle}]
    )
    assert result.code == 0 and result.reason == "sim finished", out
    assert result.exit_codes["sim"] == 0 and result.exit_codes["other"] == -signal.SIGINT
    assert result.failures == [] and stops == 0 and result.arm_stopped is None
    assert "[sim] row done" in out and "[other] idle up" in out
    assert "row done" in (tmp_path / "run" / "logs" / "sim.log").read_text()
    assert "run directory (logs, generated params): " + str(tmp_path / "run") in out


@pytest.mark.parametrize(("peers", "seen"), [([], "<unset>"), (["10.0.0.2", "10.0.0.3"], "10.0.0.2;10.0.0.3")])
def test_the_nodes_discover_as_the_graph_file_says_whatever_the_launcher_inherited(tmp_path, monkeypatch, peers, seen):
    """Secure by default: every node's discovery range and static peers are the graph file's. A ROS_STATIC_PEERS in
    the launcher's environment (a shell set up for another robot) never reaches a node: with static_peers [] the
    nodes have none, so nothing outside this computer is announced the graph."""
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.0.2.7")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    out_file = tmp_path / "env.txt"
    body = (
        "import os\n"
        f"open({str(out_file)!r}, 'w').write(os.environ.get('ROS_STATIC_PEERS', '<unset>') + ' '"
        " + os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])\n"
    )
    result, out, _ = supervise(
        tmp_path,
        [{"name": "node", "program": program(tmp_path, "env", body), "exit_ends_run": True}],
        static_peers=peers,
    )
    assert result.code == 0, out
    assert out_file.read_text() == f"{seen} LOCALHOST"


def test_required_node_failure_stops_the_arm_and_reports_the_last_lines(tmp_path):
    crash = program(
        tmp_path, "crash", "for i in range(30):\n    print(f'line {i}', flush=True)\ntime.sleep(0.3)\nsys.exit(3)\n"
    )
    idle = program(tmp_path, "idle", "time.sleep(60)\n")
    result, out, stops = supervise(
        tmp_path,
        [{"name": "planner", "program": crash}, {"name": "driver", "program": idle, "quiet": True}],
        log_tail_lines=5,
    )
    assert result.code == 1 and result.failures == ["planner"], out
    assert "node planner (pid" in out and "died unexpectedly: exit code 3 (required: ending the run)" in out
    tail = [line for line in out.splitlines() if line.startswith("[launch]   | ")]
    assert tail == [f"[launch]   | line {i}" for i in range(25, 30)]
    assert stops == 1 and result.arm_stopped is True
    assert result.exit_codes["driver"] == -signal.SIGINT


def test_not_required_death_only_reports(tmp_path):
    crash = program(tmp_path, "crash", "sys.exit(4)\n")
    done = program(tmp_path, "done", "time.sleep(1.0)\n")
    result, out, stops = supervise(
        tmp_path,
        [
            {"name": "recorder", "program": crash, "required": False},
            {"name": "sim", "program": done, "exit_ends_run": True},
        ],
    )
    assert "node recorder" in out and "exit code 4 (not required: the run goes on)" in out
    assert result.code == 0 and result.failures == ["recorder"] and stops == 0


def test_stop_arm_always_runs_on_a_normal_end_too(tmp_path):
    done = program(tmp_path, "done", "pass\n")
    result, out, stops = supervise(
        tmp_path, [{"name": "sim", "program": done, "exit_ends_run": True}], stop_arm="always"
    )
    assert result.code == 0 and stops == 1, out


def test_sigterm_escalation_and_group_sweep(tmp_path):
    stubborn = program(
        tmp_path,
        "stubborn",
        "import signal, subprocess\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "subprocess.Popen([sys.executable, '-c', 'import signal, time; "
        "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)'])\n"
        "print('up', flush=True)\ntime.sleep(60)\n",
    )
    done = program(tmp_path, "done", "time.sleep(1.0)\n")
    result, out, _ = supervise(
        tmp_path, [{"name": "stubborn", "program": stubborn}, {"name": "sim", "program": done, "exit_ends_run": True}]
    )
    assert "still running after SIGINT: stubborn: SIGTERM" in out, out
    assert result.exit_codes["stubborn"] == -signal.SIGTERM
    assert len(result.leftovers) == 1  # its grandchild (ignores SIGINT and SIGTERM), killed in the sweep
    assert "killed 1 process(es) left behind" in out


def test_a_program_that_cannot_start_is_an_error(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("")
    raw = {
        "settings": {"log_dir": str(tmp_path), "python": str(tmp_path / "no_python")},
        "nodes": [{"name": "x", "program": str(bad), "pass_ros_args": False}],
    }
    g = build_graph(raw, run_dir=tmp_path / "run")
    result = Supervisor(g, tmp_path / "run", console=io.StringIO()).run()
    assert result.code == 1 and "cannot start node 'x'" in result.reason


def test_helpers():
    assert exit_description(None) == "running"
    assert exit_description(0) == "exit code 0"
    assert exit_description(-9) == "killed by SIGKILL"
    with pytest.raises(LaunchError):
        build_graph({"nodes": [{"name": "x"}]})


def test_run_dirs_are_unique(tmp_path):
    now = datetime.datetime(2026, 1, 2, 3, 4, 5)
    a = make_run_dir(tmp_path, "spray_run", now)
    b = make_run_dir(tmp_path, "spray_run", now)
    assert a.name == "20260102-030405_spray_run" and b.name == "20260102-030405_spray_run-2"
    assert a.is_dir() and b.is_dir()


def test_children_hear_the_sigint_when_the_launcher_was_started_with_it_ignored(tmp_path):
    """A launcher started as a background job of a script inherits SIGINT ignored; its nodes must still stop at
    the SIGINT of the shutdown, not only at the SIGTERM after the timeout."""
    done = program(tmp_path, "done", "time.sleep(0.3)\n")
    idle = program(tmp_path, "idle", "time.sleep(60)\n")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        result, out, _ = supervise(
            tmp_path, [{"name": "sim", "program": done, "exit_ends_run": True}, {"name": "other", "program": idle}]
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    assert result.code == 0, out
    assert result.exit_codes["other"] == -signal.SIGINT, out


def test_a_node_with_a_longer_shutdown_timeout_may_finish_its_work(tmp_path):
    """The recorder writes its backlog after the SIGINT: with its own shutdown_timeout it is not SIGTERMed at the
    graph's timeout, while a node without one is."""
    slow = program(
        tmp_path,
        "slow",
        "import signal\ndone = []\n"
        "signal.signal(signal.SIGINT, lambda *a: done.append(1))\n"
        "print('up', flush=True)\nwhile not done:\n    time.sleep(0.01)\n"
        "time.sleep(1.5)\nprint('drained', flush=True)\n",
    )
    stubborn = program(
        tmp_path,
        "stubborn",
        "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('up', flush=True)\ntime.sleep(60)\n",
    )
    done = program(tmp_path, "done", "time.sleep(1.0)\n")
    result, out, _ = supervise(
        tmp_path,
        [
            {"name": "sim", "program": done, "exit_ends_run": True},
            {"name": "recorder", "program": slow, "shutdown_timeout": 5.0},
            {"name": "stubborn", "program": stubborn},
        ],
        shutdown_timeout=0.5,
    )
    assert result.exit_codes["recorder"] == 0, out
    assert "[recorder] drained" in out
    assert "still running after SIGINT: stubborn: SIGTERM" in out and "recorder: SIGTERM" not in out, out
    assert result.exit_codes["stubborn"] == -signal.SIGTERM


NICE_PROBE = """import os, threading
def nice(path):  # field 19 of /proc/<pid>/stat (after the command name in parentheses)
    stat = open(path).read()
    return int(stat[stat.rfind(")") + 2:].split()[16])
out = {}
t = threading.Thread(target=lambda: out.update(thread=nice(f"/proc/self/task/{threading.get_native_id()}/stat")))
t.start(); t.join()
print(f"nice {nice(f'/proc/{os.getpid()}/stat')} thread {out['thread']}", flush=True)
"""


def test_a_node_with_a_priority_runs_at_it_and_the_launcher_says_so(tmp_path):
    """Issue 13.5: `priority: {nice: 5}` is applied by the exec wrapper before exec: the process (read from
    /proc/<pid>/stat) and a thread it creates later run at nice 5; a node without one at the launcher's."""
    probe = program(tmp_path, "probe", NICE_PROBE)
    done = program(tmp_path, "done", "time.sleep(1.0)\n")
    base = os.getpriority(os.PRIO_PROCESS, 0)
    result, out, _ = supervise(
        tmp_path,
        [
            {"name": "niced", "program": probe, "priority": {"nice": 5}, "required": False},
            {"name": "plain", "program": probe, "required": False},
            {"name": "sim", "program": done, "exit_ends_run": True},
        ],
    )
    assert result.code == 0, out
    assert "[niced] nice 5 thread 5" in out, out
    assert f"[plain] nice {base} thread {base}" in out, out
    assert re.search(r"\[launch\] started niced \(pid \d+\) at nice 5: ", out), out
    assert "[launch] niced: running at nice 5" in out, out  # the wrapper's report, on the launcher's console


SLOW_CLOSER = """import signal
got = []
signal.signal(signal.SIGINT, lambda *a: got.append("INT"))
signal.signal(signal.SIGTERM, lambda *a: got.append("TERM"))
print("up", flush=True)
while "TERM" not in got:  # the SIGINT's work takes long (a recorder's backlog): only the SIGTERM hurries it
    time.sleep(0.01)
time.sleep(1.0)  # closing the bag after the SIGTERM
print("closed", flush=True)
"""


def run_with_requests(tmp_path, times):
    """A run with a slow closer, stopped by request_stop() at the given times (s after its start)."""
    import threading

    slow = program(tmp_path, "slow", SLOW_CLOSER)
    raw = {
        "settings": {"log_dir": str(tmp_path), "shutdown_timeout": 20.0, "domain_id": 65},
        "nodes": [{"name": "recorder", "program": slow, "pass_ros_args": False}],
    }
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=tmp_path / "run")
    console = io.StringIO()
    sup = Supervisor(g, tmp_path / "run", console=console)

    def requests():
        while "[recorder] up" not in console.getvalue():
            time.sleep(0.01)
        t0 = time.monotonic()
        for t in times:
            time.sleep(max(0.0, t0 + t - time.monotonic()))
            sup.request_stop("SIGINT received")

    thread = threading.Thread(target=requests, daemon=True)
    thread.start()
    result = sup.run()
    thread.join()
    return result, console.getvalue()


def test_a_second_stop_request_sigterms_at_once_and_still_waits(tmp_path):
    """Issue 14.8: two Ctrl-C 1 s apart SIGKILLed the recorder 10 ms after its SIGTERM (no footer, no
    metadata.yaml). The second request SIGTERMs at once (the recorder drops its backlog) and waits for the node
    to close: it exits 0 and says so."""
    result, out = run_with_requests(tmp_path, [0.0, 1.0])
    assert "stop requested again: recorder: SIGTERM" in out, out
    assert result.exit_codes["recorder"] == 0 and "[recorder] closed" in out, out
    assert "SIGKILL" not in out, out


def test_a_third_stop_request_kills(tmp_path):
    result, out = run_with_requests(tmp_path, [0.0, 0.5, 0.8])
    assert "stop requested again: recorder: SIGTERM" in out, out
    assert "a third stop request: recorder: SIGKILL" in out, out
    assert result.exit_codes["recorder"] == -signal.SIGKILL and "[recorder] closed" not in out, out
