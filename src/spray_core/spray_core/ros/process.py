"""Start and stop child ROS processes (tests, benchmarks, demo runners) with a sound environment.

    env = child_env(domain_id=15)                   # isolated domain, localhost discovery
    proc = subprocess.Popen([sys.executable, "-m", "spray_sim.sim_node"], env=env)
    ...
    stop_process(proc)                              # SIGTERM, then SIGKILL after the timeout
    clean_shared_memory()                           # Fast DDS segments of dead processes out of /dev/shm

Why not simply clear LD_LIBRARY_PATH: the ros-wheels-bootstrapper re-executes Python with the venv's ROS
library folders, but the workspace's own C libraries (spray_interfaces' typesupport,
`ros2_ws/install/<pkg>/lib`) come only from `install/setup.bash`. A child without them fails to create a
spray_interfaces publisher ("Could not load library libspray_interfaces__rosidl_typesupport_fastrtps_c.so").
`child_env` drops the parent's bootstrap state and rebuilds LD_LIBRARY_PATH from the lib folders of
AMENT_PREFIX_PATH, so the child bootstraps cleanly and still finds the workspace libraries.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path


def workspace_library_dirs(ament_prefix_path: str | None = None) -> list[str]:
    """`<prefix>/lib` of every AMENT_PREFIX_PATH entry that holds shared libraries, in order."""
    if ament_prefix_path is None:
        ament_prefix_path = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = ament_prefix_path
    dirs = []
    for prefix in filter(None, prefixes.split(os.pathsep)):
        lib = Path(prefix) / "lib"
        if lib.is_dir() and any(lib.glob("*.so*")) and str(lib) not in dirs:
            dirs.append(str(lib))
    return dirs


def child_env(domain_id: int | None = None, localhost: bool = True, **overrides) -> dict:
    """A copy of os.environ for a child ROS process.

    `domain_id` sets ROS_DOMAIN_ID; `localhost` sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; keyword
    overrides set variables (None removes one: FASTRTPS_DEFAULT_PROFILES_FILE=None gives Fast DDS defaults).
    """
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    libs = workspace_library_dirs(env.get("AMENT_PREFIX_PATH"))
    if libs:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(libs)
    else:
        env.pop("LD_LIBRARY_PATH", None)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    if localhost:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for key, value in overrides.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = str(value)
    return env


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM, wait up to `timeout` s, then SIGKILL. Returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@dataclass
class ShmClean:
    """What `fastdds shm clean` did: zombie segments and ports removed, those in use (left)."""

    segments_cleaned: int
    ports_cleaned: int
    segments_in_use: int
    ports_in_use: int
    output: str

    def text(self) -> str:
        return (
            f"removed {self.segments_cleaned} shared-memory segment(s) and {self.ports_cleaned} port(s) of dead "
            f"processes ({self.segments_in_use} segment(s), {self.ports_in_use} port(s) in use left)"
        )


def find_fastdds() -> list[str] | None:
    """The command that runs Fast DDS's `fastdds` tool: its Python script run by this interpreter (the `fastdds`
    shell wrapper calls whatever `python3` is first on PATH), else `fastdds` on PATH; None when there is none."""
    for prefix in dict.fromkeys([sys.prefix, *[str(Path(p).parent) for p in filter(None, [shutil.which("fastdds")])]]):
        script = Path(prefix) / "tools" / "fastdds" / "fastdds.py"
        if script.is_file():
            return [sys.executable, str(script)]
    exe = shutil.which("fastdds")
    return [exe] if exe else None


def clean_shared_memory(command: list[str] | None = None, timeout: float = 30.0, log=None) -> ShmClean | None:
    """`fastdds shm clean`: removes the Fast DDS shared-memory segments (about 35 MB each with the shipped profile)
    and ports in /dev/shm whose lock is no longer held, i.e. those of dead processes (a SIGKILLed node leaves its
    own behind); a live process holds its lock, so its segment stays. Returns what was done, or None (said
    through `log`, default stderr) when the tool is missing or fails: the caller goes on either way."""

    def say(text):
        (log or (lambda t: print(t, file=sys.stderr, flush=True)))(text)

    cmd = command or find_fastdds()
    if cmd is None:
        say("fastdds not found: the shared memory of dead processes is not cleaned (/dev/shm/fastrtps_*)")
        return None
    try:
        r = subprocess.run(
            [*cmd, "shm", "clean"], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        say(f"fastdds shm clean failed ({exc}): the shared memory of dead processes is not cleaned")
        return None
    numbers = {}
    for key, pattern in (
        ("ports_in_use", r"(\d+) ports in use"),
        ("segments_in_use", r"(\d+) segments in use"),
        ("ports_cleaned", r"(\d+) zombie ports cleaned"),
        ("segments_cleaned", r"(\d+) zombie segments cleaned"),
    ):
        m = re.search(pattern, r.stdout)
        numbers[key] = int(m.group(1)) if m else 0
    if r.returncode != 0 or "shm.clean" not in r.stdout:
        say(f"fastdds shm clean failed (exit code {r.returncode}): {(r.stderr or r.stdout).strip()[-300:]}")
        return None
    return ShmClean(output=r.stdout, **numbers)
