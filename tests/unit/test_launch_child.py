"""spray_launch.child, the launcher's exec wrapper: the death signal survives exec, a child whose launcher is already
gone does not start, the scheduling priority is applied before exec, and a refused priority (EPERM) is reported
while the program runs anyway at normal priority.

Run: scripts/run.sh python -m pytest tests/unit/test_launch_child.py -q
"""

import errno
import os
import signal
import subprocess
import sys

import pytest

from spray_launch import child
from spray_launch.supervisor import CHILD_WRAPPER, wrapper_command

PDEATHSIG_PROBE = (
    "import ctypes; libc = ctypes.CDLL(None); v = ctypes.c_int(); "
    "libc.prctl(2, ctypes.byref(v), 0, 0, 0); import signal; "  # PR_GET_PDEATHSIG
    "print('pdeathsig', v.value, 'usr1 blocked', signal.SIGUSR1 in signal.pthread_sigmask("
    "signal.SIG_BLOCK, []), 'sigint', signal.getsignal(signal.SIGINT) is signal.default_int_handler,"
    " flush=True)"
)


def test_the_death_signal_and_the_mask_survive_exec():
    argv = wrapper_command([sys.executable, "-c", PDEATHSIG_PROBE], os.getpid(), death_signal="USR1", block="USR1")
    assert argv[:5] == [sys.executable, "-I", "-S", str(CHILD_WRAPPER), "--parent"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["pdeathsig", str(int(signal.SIGUSR1)), "usr1", "blocked", "True", "sigint", "True"]
    r = subprocess.run(
        wrapper_command([sys.executable, "-c", PDEATHSIG_PROBE], os.getpid()),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.stdout.split()[:2] == ["pdeathsig", str(int(signal.SIGTERM))] and "blocked False" in r.stdout


def test_sigint_is_reset_when_the_launcher_ignores_it():
    """A launcher started in the background of a script has SIGINT ignored: its children must not inherit that."""
    probe = "import signal; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    r = subprocess.run(
        wrapper_command([sys.executable, "-c", probe], os.getpid()),
        capture_output=True,
        text=True,
        timeout=30,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    assert r.stdout.strip() == "True", r.stderr


def test_a_child_whose_launcher_is_gone_does_not_start(monkeypatch, capsys):
    monkeypatch.setattr(os, "execvp", lambda *a: pytest.fail(f"exec despite a dead launcher: {a}"))
    assert child.main(["--parent", str(os.getppid() + 100000), "--", "true"]) == child.EXIT_PARENT_GONE
    assert "is gone: not starting true" in capsys.readouterr().err


def test_a_refused_priority_is_reported_and_the_program_runs_anyway(monkeypatch, capsys):
    def refuse(*_):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    ok, report = child.apply_priority({"nice": -10}, setpriority=refuse)
    assert not ok and report == ("nice -10 not permitted (EPERM: Operation not permitted): running at normal priority")
    ok, report = child.apply_priority({"policy": "fifo", "priority": 10}, sched_setscheduler=refuse)
    assert not ok and report.startswith("SCHED_FIFO priority 10 not permitted (EPERM")
    # the wrapper itself: reports on stdout (the launcher repeats the line) and still execs the program
    execs = []
    monkeypatch.setattr(os, "setpriority", refuse)
    monkeypatch.setattr(os, "execvp", lambda prog, argv: execs.append((prog, argv)))
    assert child.main(["--parent", str(os.getppid()), "--nice", "-10", "--", "prog", "--x"]) == 0
    assert execs == [("prog", ["prog", "--x"])]
    assert capsys.readouterr().out == (
        f"{child.REPORT_PREFIX}nice -10 not permitted (EPERM: Operation not permitted): running at normal priority\n"
    )


def test_a_granted_priority_is_applied(monkeypatch):
    calls = []
    ok, report = child.apply_priority(
        {"nice": 5},
        setpriority=lambda *a: calls.append(a),
        autogroup_nice=lambda n: calls.append(("autogroup", n)) or True,
    )
    assert ok and report == "running at nice 5 (its autogroup's too)"
    assert calls == [(os.PRIO_PROCESS, 0, 5), ("autogroup", 5)]
    ok, report = child.apply_priority({"nice": 5}, setpriority=lambda *a: None, autogroup_nice=lambda n: False)
    assert ok and report == "running at nice 5"  # no autogroups, or not its own group

    def refuse(_):
        raise PermissionError(errno.EACCES, "Permission denied")

    ok, report = child.apply_priority({"nice": -10}, setpriority=lambda *a: None, autogroup_nice=refuse)
    assert ok and report == (
        "running at nice -10 (its autogroup's nice not set: Permission denied; it counts "
        "against its own session's processes only)"
    )
    ok, report = child.apply_priority(
        {"policy": "rr", "priority": 3},
        sched_setscheduler=lambda pid, pol, param: calls.append((pid, pol, param.sched_priority)),
    )
    assert ok and report == "running at SCHED_RR priority 3" and calls[-1] == (0, os.SCHED_RR, 3)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["prog"], "expected options, then --"),
        (["--"], "no program after --"),
        (["--nice", "1", "--policy", "fifo", "--", "p"], "give --nice N, or --policy"),
        (["--policy", "batch", "--priority", "1", "--", "p"], "--policy must be one of"),
        (["--bogus", "1", "--", "p"], "unknown option --bogus"),
    ],
)
def test_bad_wrapper_arguments(argv, message, capsys):
    assert child.main(argv) == child.EXIT_USAGE
    assert message in capsys.readouterr().err
