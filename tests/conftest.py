"""Shared fixtures: ROS domain ids handed out so that no two tests (nor two test runs on this machine) share one.

    def test_x(ros_domain):              # one id, held for the test
    def test_y(ros_domains):             # several: ros_domains(2) -> [a, b]

An id is held by an flock on `<tmp>/spray_ros_domains/<id>.lock` for the test's duration, so concurrent pytest
runs (two checkouts, a CI job beside a developer's run) pick different ids; a crashed run's locks vanish with its
process. Ids 1..101 (0 is what a user's own graph uses by default; the ROS 2 docs keep 0..101 safe on Linux).

After every test, processes the test started and left running (its children and theirs, zombies aside) are
stopped the way the nodes are (SIGTERM, SIGKILL after 5 s) and named in a warning: no test leaves a node running
into the next one.

At the session's start `fastdds shm clean` removes the Fast DDS shared-memory segments of dead processes (each
SIGKILLed node of earlier runs left ~35 MB in /dev/shm); a live process's segment stays (its lock is held).
"""

from __future__ import annotations

import fcntl
import os
import signal
import tempfile
import time
import warnings
from pathlib import Path

import pytest

DOMAIN_RANGE = range(1, 102)
LOCK_DIR = Path(tempfile.gettempdir()) / "spray_ros_domains"


class DomainPool:
    def __init__(self):
        self._held: list = []

    def take(self) -> int:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        for domain in DOMAIN_RANGE:
            fd = os.open(LOCK_DIR / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self._held.append(fd)
            return domain
        raise RuntimeError(f"no free ROS domain id in {DOMAIN_RANGE} (locks in {LOCK_DIR})")

    def release(self) -> None:
        for fd in self._held:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        self._held.clear()


@pytest.fixture(scope="session", autouse=True)
def clean_dead_shared_memory():
    """Once per test session: the shared memory of dead processes out of /dev/shm (spray_core.ros.process)."""
    from spray_core.ros.process import clean_shared_memory

    clean_shared_memory()
    yield


@pytest.fixture
def ros_domains():
    """A factory: ros_domains(n) -> n distinct domain ids, held until the test ends."""
    pool = DomainPool()
    yield lambda n=1: [pool.take() for _ in range(n)]
    pool.release()


@pytest.fixture
def ros_domain(ros_domains) -> int:
    """One ROS domain id of the test's own."""
    return ros_domains(1)[0]


@pytest.fixture(scope="module")
def module_ros_domain():
    """One ROS domain id for a module-scoped fixture (a run shared by several tests)."""
    pool = DomainPool()
    yield pool.take()
    pool.release()


# Helpers of the pytest process itself that live until it exits, by design (not a test's leftover).
OWN_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def live_descendants(pid: int) -> dict[int, str]:
    """{pid: command line} of the live (not zombie) processes below `pid`, read from /proc."""
    parents, names = {}, {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) ": state, ppid, ...
            if fields[0] == "Z":
                continue
            parents[int(entry.name)] = int(fields[1])
            names[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):  # gone meanwhile
            continue
    found, frontier = {}, [pid]
    while frontier:
        parent = frontier.pop()
        for child, ppid in parents.items():
            if ppid == parent and child not in found:
                found[child] = names[child].strip()
                frontier.append(child)
    return found


def stop_pids(pids, timeout_s: float = 5.0) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and live_descendants(os.getpid()).keys() & set(pids):
            time.sleep(0.05)
        if not live_descendants(os.getpid()).keys() & set(pids):
            return


@pytest.fixture(autouse=True)
def no_leftover_processes(request):
    """After the test: its leftover processes stopped (SIGTERM, then SIGKILL) and named in a warning."""
    before = set(live_descendants(os.getpid()))
    yield
    left = {
        pid: cmd
        for pid, cmd in live_descendants(os.getpid()).items()
        if pid not in before and not any(helper in cmd for helper in OWN_HELPERS)
    }
    if left:
        stop_pids(list(left))
        warnings.warn(
            f"{request.node.nodeid} left {len(left)} process(es) running, stopped now: "
            + "; ".join(f"{pid} {cmd[:120]}" for pid, cmd in left.items()),
            stacklevel=1,
        )


def pytest_collection_modifyitems(items):
    """Node-level tests get one rerun (pytest-rerunfailures; the run's summary counts every rerun, "R"): their
    processes meet over DDS discovery, which on a loaded 2-core machine now and then loses the first messages of a
    new link (full runs here: 2-3 of 1,125 tests failing, a different few each run, each passing alone). A test
    that fails twice fails the run, safety properties included; unit tests never rerun."""
    for item in items:
        if "integration" in item.path.parts and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=2))


# The failed attempt of each rerun test, for the run's summary: pytest-rerunfailures reports a rerun without its
# error, and a flake that CI met once is otherwise gone with the log's passed rerun.
_RERUN_ERRORS: list[tuple[str, list[str]]] = []
RERUN_ERROR_LINES = 12  # of each failed attempt: its "E" lines (the error) and the line that raised


def pytest_runtest_logreport(report):
    if report.outcome != "rerun" or not report.longrepr:
        return
    lines = report.longreprtext.splitlines()
    errors = [line for line in lines if line.startswith("E ")]
    where = [line for line in lines if line.startswith(("tests/", "src/")) and ":" in line]
    _RERUN_ERRORS.append((f"{report.nodeid} ({report.when})", (errors or lines[-3:])[:RERUN_ERROR_LINES] + where[-1:]))


def pytest_terminal_summary(terminalreporter):
    if not _RERUN_ERRORS:
        return
    terminalreporter.section("why each rerun was needed (its failed attempt)")
    for test, lines in _RERUN_ERRORS:
        terminalreporter.write_line(test)
        for line in lines:
            terminalreporter.write_line(f"    {line[:300]}")
