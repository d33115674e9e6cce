"""The supervisor: starts the graph's processes, logs them, reacts to a death, stops the arm, shuts down.

Plain Python (subprocess, threads, signals), no rclpy: the arm stop is the graph's arm guard
(`spray_arm_driver.arm_guard`, a node of the graph file like any other, named by `settings.arm_guard`), which
the supervisor triggers with SIGUSR1; the launcher knows nothing of the arm's joints.

    graph = build_graph(load_graph_file(path), source=path, run_dir=run_dir, overrides=["method=baseline"])
    sup = Supervisor(graph, run_dir)
    sup.prepare()            # resolves every program and params file and checks every node's parameters
                             # against its typed configuration (LaunchError before anything starts)
    result = sup.run()       # starts, supervises until the end of the run, shuts down; RunResult
    # from a signal handler: sup.request_stop("SIGTERM")

Each child runs in its own process group (start_new_session), so a stop reaches its own children too, and
through the exec wrapper `spray_launch.child` (child.py): a death signal (SIGTERM; the guard's is SIGUSR1) that
the kernel sends when the launcher dies, even by kill -9, the launcher's pid checked against the race, SIGINT and
SIGQUIT at their defaults, the node's scheduling `priority` applied before exec.

Deaths: a thread per child blocks in waitpid, so a death is seen within about a millisecond; a required node's
death (stop_arm: on_failure / always) triggers the arm guard from that thread at once, before anything else
(the zero commands go out from a publisher that has been matched since the start), then the run ends.

Stop: SIGINT to every group, `shutdown_timeout` s (the node's own, else the setting's), SIGTERM, the timeout
again, SIGKILL; then every group that still has a member is killed (no process left behind). A second stop
request (Ctrl-C again, SIGTERM) sends the SIGTERM at once (the recorder then closes a valid bag without its
backlog) and still waits for the timeouts; only a third request kills at once.
"""

from __future__ import annotations

import collections
import datetime
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spray_core.ros.process import child_env, clean_shared_memory

from .child import describe_priority
from .graph import (
    Graph,
    LaunchError,
    NodeSpec,
    Process,
    ResolvedNode,
    command_line,
    container_document,
    group_processes,
    highest_priority,
    merged_env,
    resolve_programs,
    write_params_file,
)
from .validation import validate_parameters

POLL_S = 0.05  # the main loop's wake-up period when nothing happens (a death or a stop request wakes it at once)
CHILD_WRAPPER = Path(__file__).resolve().with_name("child.py")
WRAPPER_REPORT = "spray_launch.child: "  # child.REPORT_PREFIX: lines repeated on the launcher's console
GUARD_STOP_SENT = "arm guard: stop sent"  # spray_arm_driver.arm_guard.STOP_SENT
GUARD_TRIGGER = signal.SIGUSR1


def make_run_dir(log_dir, graph_name: str, now: datetime.datetime | None = None) -> Path:
    """A new `<log_dir>/<YYYYmmdd-HHMMSS>_<graph_name>` (suffix -2, -3 ... when it exists)."""
    now = now or datetime.datetime.now()
    base = Path(log_dir) / f"{now:%Y%m%d-%H%M%S}_{graph_name}"
    path, i = base, 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            i += 1
            path = base.with_name(f"{base.name}-{i}")


def exit_description(code: int | None) -> str:
    """ "exit code 3" / "killed by SIGKILL" / "running"."""
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def wrapper_command(
    argv: list,
    parent: int,
    death_signal: str = "TERM",
    priority: dict | None = None,
    block: str | None = None,
    python: str | None = None,
) -> list[str]:
    """argv of a child through the exec wrapper (child.py: death signal, parent check, default SIGINT/SIGQUIT,
    priority, then exec of `argv`)."""
    cmd = [
        python or sys.executable,
        "-I",
        "-S",
        str(CHILD_WRAPPER),
        "--parent",
        str(parent),
        "--death-signal",
        death_signal,
    ]
    if block:
        cmd += ["--block-signal", block]
    if priority and "nice" in priority:
        cmd += ["--nice", str(priority["nice"])]
    elif priority:
        cmd += ["--policy", priority["policy"], "--priority", str(priority["priority"])]
    return [*cmd, "--", *argv]


def _python_path_for_helper() -> str:
    """PYTHONPATH that lets the helper import spray_launch and spray_core even from a source checkout."""
    import spray_core

    dirs = [str(Path(__file__).resolve().parents[1]), str(Path(spray_core.__file__).resolve().parents[1])]
    old = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join(dict.fromkeys([*dirs, *filter(None, old.split(os.pathsep))]))


def container_command(spec_file: Path, python: str | None = None) -> list[str]:
    """argv of a container process (spray_launch.container) running the components of `spec_file`."""
    return [python or sys.executable, "-m", "spray_launch.container", str(spec_file)]


def write_container_spec(process: Process, generated_params: dict, executor: str, directory) -> Path:
    """Write the container's spec file `<directory>/<container>.container.yaml` (graph.container_document)."""
    spec_file = Path(directory) / f"{process.name}.container.yaml"
    spec_file.parent.mkdir(parents=True, exist_ok=True)
    spec_file.write_text(
        f"# Generated by spray_launch: the nodes of container {process.name}.\n"
        + yaml.safe_dump(container_document(process, generated_params, executor), sort_keys=False)
    )
    return spec_file


def container_node(process: Process) -> ResolvedNode:
    """The container as the supervisor sees it: one child, required if any member is, quiet if all are, the
    members' environments and outputs (labelled `<node>.<label>` like a lone node's)."""
    specs = [m.spec for m in process.members]
    env = merged_env(process)
    # spray_launch importable (a source checkout too), after the members' own PYTHONPATH (their components)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [env.get("PYTHONPATH"), _python_path_for_helper()]))
    timeouts = [s.shutdown_timeout for s in specs if s.shutdown_timeout is not None]
    spec = NodeSpec(
        name=process.name,
        module="spray_launch.container",
        env=env,
        shutdown_timeout=max(timeouts) if timeouts else None,
        priority=highest_priority(s.priority for s in specs),
        required=any(s.required for s in specs),
        quiet=all(s.quiet for s in specs),
        outputs={f"{s.name}.{k}": v for s in specs for k, v in s.outputs.items()},
    )
    return ResolvedNode(spec, [], [])


@dataclass
class Child:
    node: ResolvedNode  # a lone node, or the container's (container_node)
    argv: list
    params_file: Path  # the generated params file (a container: its spec file)
    log_path: Path
    members: list = field(default_factory=list)  # the node names a container runs; empty for a lone node
    proc: subprocess.Popen | None = None
    reader: threading.Thread | None = None
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))
    exit_code: int | None = None  # set by its waiter thread (waitpid) the moment it ends
    handled: bool = False
    waiter: threading.Thread | None = None
    died_at: float | None = None  # time.monotonic() when its waitpid returned
    stop_sent: threading.Event = field(default_factory=threading.Event)  # the guard's "stop sent" line seen

    @property
    def name(self) -> str:
        return self.node.spec.name

    @property
    def label(self) -> str:
        """ "node planner" / "container control [moment_extractor, planner, velocity_driver]"."""
        return f"container {self.name} [{', '.join(self.members)}]" if self.members else f"node {self.name}"


@dataclass
class RunResult:
    code: int  # 0: normal end (exit_ends_run node done, or a requested stop); 1: a required node failed
    reason: str
    run_dir: Path
    exit_codes: dict  # node -> exit code (negative: killed by that signal)
    outputs: dict  # "node.label" -> path
    failures: list  # names of the nodes that died unexpectedly
    arm_stopped: bool | None  # None: no stop attempted; True/False: the arm guard's confirmation
    leftovers: list  # pids killed in the final sweep
    stop_latency_ms: float | None = None  # a death -> its trigger of the arm guard (the supervisor's part)


class Supervisor:
    def __init__(self, graph: Graph, run_dir, console=None, ament_prefix_path: str | None = None):
        self.graph = graph
        self.s = graph.settings
        self.run_dir = Path(run_dir)
        self.console = console if console is not None else sys.stdout
        self.ament_prefix_path = ament_prefix_path
        self.children: list[Child] = []
        self._console_lock = threading.Lock()
        self._state_lock = threading.Lock()  # the waiter threads and the main loop
        self._wake = threading.Event()  # a child ended or a stop was requested
        self._stop_reason: str | None = None
        self._signals = 0
        self._shutting_down = False
        self._guard_triggered: float | None = None  # time.monotonic() of the SIGUSR1 to the guard
        self.arm_stopped: bool | None = None
        self.stop_latency_ms: float | None = None

    # ------------------------------------------------------------------------------------- console
    def say(self, text: str) -> None:
        with self._console_lock:
            for line in text.splitlines() or [""]:
                self.console.write(f"[launch] {line}\n")
            self.console.flush()

    def _echo(self, child: Child, line: str) -> None:
        if line.startswith(WRAPPER_REPORT):  # the exec wrapper's word (priority refused, ...): on the console
            self.say(f"{child.name}: {line[len(WRAPPER_REPORT) :]}")
            return
        if self.s["quiet"] or child.node.spec.quiet:
            return
        with self._console_lock:
            self.console.write(f"[{child.name}] {line}\n")
            self.console.flush()

    # ------------------------------------------------------------------------------------- prepare
    def prepare(self) -> list[Child]:
        """Resolve programs and params files (raises LaunchError listing every problem), write the generated
        params files (and the containers' spec files) and the resolved graph into the run directory. Every node's
        merged parameters are checked against its typed configuration first (`validation.validate_parameters`:
        one LaunchError naming each bad key, before any file is written); a node whose configuration the
        launcher does not know is said on the console."""
        resolved = resolve_programs(self.graph, self.ament_prefix_path)
        for warning in validate_parameters(self.graph, self.ament_prefix_path):
            self.say(f"WARNING: {warning}")
        params_dir = self.run_dir / "params"
        logs_dir = self.run_dir / "logs"
        logs_dir.mkdir(parents=True, exist_ok=True)
        pfiles = {n.spec.name: write_params_file(n.spec, self.graph.use_sim_time, params_dir) for n in resolved}
        self.children = []
        for proc in group_processes(resolved):
            if not proc.container:
                node = proc.members[0]
                self.children.append(
                    Child(
                        node,
                        command_line(node, pfiles[node.spec.name]),
                        pfiles[node.spec.name],
                        logs_dir / f"{node.spec.name}.log",
                    )
                )
                continue
            spec_file = write_container_spec(proc, pfiles, self.s["container_executor"], params_dir)
            self.children.append(
                Child(
                    container_node(proc),
                    container_command(spec_file, self.s.get("python")),
                    spec_file,
                    logs_dir / f"{proc.name}.log",
                    members=[m.spec.name for m in proc.members],
                )
            )
        container_of = {m: c.name for c in self.children for m in c.members}
        summary = {
            "source": str(self.graph.source) if self.graph.source else None,
            "settings": self.s,
            "disabled": self.graph.disabled,
            # every node's own command line (how it runs alone, e.g. to replay a bag), and its container
            "nodes": {
                n.spec.name: {
                    "argv": command_line(n, pfiles[n.spec.name]),
                    "required": n.spec.required,
                    "exit_ends_run": n.spec.exit_ends_run,
                    "container": container_of.get(n.spec.name),
                }
                for n in resolved
            },
            "processes": {
                c.name: {"argv": c.argv, "nodes": c.members or [c.name], "priority": c.node.spec.priority}
                for c in self.children
            },
            "arm_guard": self.guard.name if self.guard else None,
        }
        (self.run_dir / "launch.yaml").write_text(yaml.safe_dump(summary, sort_keys=False))
        return self.children

    @property
    def guard(self) -> Child | None:
        """The arm guard's child (settings.arm_guard), if the graph has it."""
        name = self.s.get("arm_guard")
        return next((c for c in self.children if c.name == name and not c.members), None) if name else None

    # ---------------------------------------------------------------------------------------- start
    def _env(self, extra: dict) -> dict:
        # discovery as the graph file says (LOCALHOST by default: nothing beyond this computer), its peers and no
        # others: a ROS_STATIC_PEERS the launcher inherited is dropped (None removes it)
        env = child_env(
            domain_id=self.s["domain_id"],
            localhost=False,
            ROS_AUTOMATIC_DISCOVERY_RANGE=self.s["discovery_range"],
            ROS_STATIC_PEERS=";".join(self.s["static_peers"]) or None,
        )
        env.setdefault("PYTHONUNBUFFERED", "1")  # log lines as they come, not at exit
        env.update(extra)
        return env

    def _start(self, child: Child) -> None:
        """Start a child through the exec wrapper (from the thread that runs the supervisor: the death signal is
        tied to it), with its log reader and its waiter thread."""
        if shutil.which(child.argv[0]) is None:
            raise LaunchError(f"cannot start node {child.name!r} ({child.argv[0]}): no such executable program")
        is_guard = child is self.guard
        argv = wrapper_command(
            child.argv,
            os.getpid(),
            death_signal="USR1" if is_guard else "TERM",
            priority=child.node.spec.priority,
            block="USR1" if is_guard else None,
        )
        log = open(child.log_path, "ab", buffering=0)  # noqa: SIM115 (closed by the reader thread)
        log.write(f"# {' '.join(child.argv)}\n".encode())
        try:
            child.proc = subprocess.Popen(
                argv,
                env=self._env(child.node.spec.env),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                cwd=str(self.run_dir),
            )
        except OSError as exc:
            log.close()
            raise LaunchError(f"cannot start node {child.name!r} ({child.argv[0]}): {exc}") from exc
        child.reader = threading.Thread(target=self._read, args=(child, log), daemon=True, name=f"log-{child.name}")
        child.reader.start()
        child.waiter = threading.Thread(target=self._wait_child, args=(child,), daemon=True, name=f"wait-{child.name}")
        child.waiter.start()
        members = f" [{', '.join(child.members)}]" if child.members else ""
        prio = f" at {describe_priority(child.node.spec.priority)}" if child.node.spec.priority else ""
        self.say(f"started {child.name} (pid {child.proc.pid}){members}{prio}: {' '.join(child.argv)}")

    def _wait_child(self, child: Child) -> None:
        """Waiter thread: block in waitpid; on a death that must stop the arm, trigger the guard right here."""
        rc = child.proc.wait()
        now = time.monotonic()
        with self._state_lock:
            child.died_at = now
            if self._stops_arm(child, rc):
                self._trigger_guard(f"{child.label} died ({exit_description(rc)})", now)
        self._wake.set()

    def _stops_arm(self, child: Child, rc: int) -> bool:
        """A death the arm must be stopped for: a required node's unexpected end, outside the shutdown."""
        spec = child.node.spec
        if self._shutting_down or self.s["stop_arm"] == "never" or child is self.guard:
            return False
        return spec.required and not (rc == 0 and spec.exit_ends_run)

    def _trigger_guard(self, why: str, since: float | None = None) -> bool:
        """SIGUSR1 to the arm guard (once per run); True when it was sent. Safe from any thread."""
        guard = self.guard
        if self._guard_triggered is not None:
            return True
        if guard is None or guard.proc is None or guard.proc.returncode is not None:
            return False
        guard.stop_sent.clear()
        try:
            os.kill(guard.proc.pid, GUARD_TRIGGER)
        except ProcessLookupError:
            return False
        self._guard_triggered = time.monotonic()
        if since is not None:
            self.stop_latency_ms = (self._guard_triggered - since) * 1e3
        self.say(f"arm guard {guard.name} triggered: {why}")
        return True

    def _read(self, child: Child, log) -> None:
        try:
            for raw in iter(child.proc.stdout.readline, b""):
                log.write(raw)
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                child.tail.append(line)
                if line.startswith(GUARD_STOP_SENT):
                    child.stop_sent.set()
                self._echo(child, line)
        finally:
            log.close()
            child.proc.stdout.close()

    # -------------------------------------------------------------------------------------- control
    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the run to end (safe from a signal handler); a second request during shutdown skips the waits."""
        self._signals += 1
        if self._stop_reason is None:
            self._stop_reason = reason
        self._wake.set()

    def run(self) -> RunResult:
        """Start every node (prepare() first if not done), supervise, shut down; return the RunResult."""
        if not self.children:
            self.prepare()
        failures: list[str] = []
        code, reason, stop_arm = 0, "", False
        try:
            if self.s.get("clean_shm", True):
                self.clean_shm()
            if self.s["stop_arm"] != "never" and self.guard is None:
                self.say(
                    f"WARNING: no arm guard in the graph (settings.arm_guard: {self.s.get('arm_guard')!r}): "
                    "a node's death cannot stop the arm"
                )
            for child in self.children:
                if self._stop_reason is not None:
                    break
                self._start(child)
            while True:
                self._wake.clear()  # before looking: a death or request after this wakes the wait below
                if self._stop_reason is not None:
                    reason = self._stop_reason
                    stop_arm = self.s["stop_arm"] == "always"
                    break
                ended = self._check_children(failures)
                if ended is not None:
                    code, reason, stop_arm = ended
                    break
                self._wake.wait(POLL_S)
        except LaunchError as exc:
            code, reason, stop_arm = 1, str(exc), self.s["stop_arm"] != "never"
            self.say(f"ERROR: {exc}")
        except BaseException:
            self._shutdown(self.s["stop_arm"] != "never")
            raise
        self.say(f"ending the run: {reason}")
        leftovers = self._shutdown(stop_arm)
        result = RunResult(
            code=code,
            reason=reason,
            run_dir=self.run_dir,
            exit_codes={c.name: c.exit_code for c in self.children if c.proc is not None},
            outputs={
                (k if c.members else f"{c.name}.{k}"): v for c in self.children for k, v in c.node.spec.outputs.items()
            },
            failures=failures,
            arm_stopped=self.arm_stopped,
            leftovers=leftovers,
            stop_latency_ms=self.stop_latency_ms,
        )
        self._summary(result)
        return result

    def _check_children(self, failures: list) -> tuple | None:
        """React to exits; returns (code, reason, stop_arm) when the run must end, else None."""
        for child in self.children:
            if child.proc is None or child.handled or child.died_at is None:
                continue
            rc = child.proc.returncode
            child.handled, child.exit_code = True, rc
            spec = child.node.spec
            if rc == 0 and spec.exit_ends_run:
                self.say(f"{child.name} finished (exit code 0): the run is complete")
                return 0, f"{child.name} finished", self.s["stop_arm"] == "always"
            failures.append(child.name)
            if child.reader is not None:
                child.reader.join(timeout=1.0)  # the last lines of its log
            n = self.s["log_tail_lines"]
            tail = list(child.tail)[-n:] if n else []
            policy = "required: ending the run" if spec.required else "not required: the run goes on"
            self.say(
                f"ERROR: {child.label} (pid {child.proc.pid}) died unexpectedly: {exit_description(rc)} "
                f"({policy}); log {child.log_path}" + (f"; last {len(tail)} lines:" if tail else "")
            )
            for line in tail:
                self.say(f"  | {line}")
            if child is self.guard and self.s["stop_arm"] != "never":
                self.say("WARNING: the arm guard is gone: a death can no longer stop the arm")
            if spec.required:
                return 1, f"required node {child.name} died ({exit_description(rc)})", self.s["stop_arm"] != "never"
        if all(c.handled for c in self.children if c.proc is not None):
            return (1 if failures else 0), "every node has exited", False
        return None

    def clean_shm(self):
        """`fastdds shm clean` before the graph starts: every killed process leaves its ~35 MB Fast DDS segment in
        /dev/shm (204 files after a day of runs, issue 14.12); only segments whose lock is free (their process
        is dead) go. A missing tool is said, and the run goes on."""
        result = clean_shared_memory(log=lambda text: self.say(f"WARNING: {text}"))
        if result is not None:
            self.say(f"shared memory: {result.text()}")
        return result

    # ------------------------------------------------------------------------------------ stop, end
    def stop_arm(self, wait: bool = True) -> bool:
        """Stop the arm through the arm guard (triggered now unless a death already did); with `wait`, wait for
        its confirmation (`confirm_arm_stop`). True when triggered (and confirmed, with `wait`)."""
        with self._state_lock:
            sent = self._trigger_guard("the run ends (stop_arm: always)" if self._guard_triggered is None else "")
        guard = self.guard
        if not sent:
            why = (
                "no arm guard in the graph"
                if guard is None or guard.proc is None
                else f"the arm guard is not running ({exit_description(guard.proc.returncode)})"
            )
            self.say(f"ERROR: cannot stop the arm: {why}")
            return False
        latency = f", {self.stop_latency_ms:.1f} ms after the death" if self.stop_latency_ms is not None else ""
        self.say(f"stopping the arm: arm guard {guard.name} (pid {guard.proc.pid}) triggered{latency}")
        return self.confirm_arm_stop() if wait else True

    def confirm_arm_stop(self) -> bool:
        """Wait (bounded) for the triggered guard's confirmation that its stop went out; True when it did."""
        guard = self.guard
        if guard is None or guard.proc is None:
            return False
        deadline = time.monotonic() + self.s["stop_arm_duration"] + 5.0
        while (
            not guard.stop_sent.is_set()
            and guard.proc.returncode is None
            and time.monotonic() < deadline
            and self._signals < 2
        ):
            guard.stop_sent.wait(POLL_S)
        if not guard.stop_sent.is_set() and guard.reader is not None and guard.proc.returncode is not None:
            guard.reader.join(timeout=1.0)  # it ended: its last lines
        ok = guard.stop_sent.is_set()
        last = next((line for line in reversed(guard.tail) if line.startswith(GUARD_STOP_SENT)), None)
        self.say(
            f"arm stop sent: {last}"
            if ok
            else f"ERROR: the arm guard did not confirm the stop ({exit_description(guard.proc.returncode)}); "
            f"log {guard.log_path}"
        )
        return ok

    @staticmethod
    def _kill_group(pgid: int, sig) -> bool:
        try:
            os.killpg(pgid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def _shutdown(self, stop_arm: bool) -> list[int]:
        """Stop the arm if asked, then SIGINT / SIGTERM / SIGKILL every child's process group; returns the pids
        found alive in a group after its leader ended (killed)."""
        with self._state_lock:
            if self._shutting_down:
                return []
            self._shutting_down = True  # from here on, deaths are expected: no more guard triggers
        self._signals = max(self._signals, 1)  # the shutdown is the first request; the next ones hurry it
        started = [c for c in self.children if c.proc is not None]
        guard = [c for c in started if c is self.guard]
        if stop_arm:
            triggered = self.stop_arm(wait=False)
        # The rest of the graph stops at once, not after the guard's stop: a control chain still running would
        # go on commanding the arm between the guard's zero commands (seen: 370 ms to rest instead of 145 after
        # a required node's death); its own last words are zero commands and a closed nozzle too.
        self._escalate([c for c in started if c not in guard])
        if stop_arm:
            self.arm_stopped = triggered and self.confirm_arm_stop()
        self._escalate(guard)
        leftovers = []
        for c in started:  # leaders and whatever they left in their group
            members = _group_members(c.proc.pid)
            if c.proc.poll() is not None:
                leftovers += members
            if members or c.proc.poll() is None:
                self._kill_group(c.proc.pid, signal.SIGKILL)
        for c in started:
            c.proc.wait()
            if c.exit_code is None:
                c.exit_code = c.proc.returncode
            if c.reader is not None:
                c.reader.join(timeout=2.0)
        if leftovers:
            self.say(f"killed {len(leftovers)} process(es) left behind in the nodes' groups: {leftovers}")
        return leftovers

    def _timeout(self, child: Child) -> float:
        t = child.node.spec.shutdown_timeout
        return self.s["shutdown_timeout"] if t is None else t

    def _escalate(self, started: list) -> None:
        """SIGINT to every child; a child still running after its shutdown timeout gets SIGTERM, and after the
        timeout again it is left for the SIGKILL (each child on its own clock: the recorder may need longer to
        write its backlog than the nodes need to stop). A second stop request sends the SIGTERM to every child at
        once (the recorder drops its backlog and closes a valid bag) and still waits the timeouts; a third one
        stops waiting (SIGKILL)."""
        now = time.monotonic()
        deadline, termed = {}, set()
        for c in reversed(started):
            if c.proc.poll() is None:
                self._kill_group(c.proc.pid, signal.SIGINT)
            deadline[c.name] = now + self._timeout(c)
        while True:
            alive = [c for c in started if c.proc.poll() is None]
            if not alive or self._signals >= 3:
                break
            now = time.monotonic()
            hurry = self._signals >= 2  # asked again: SIGTERM now, not after the timeout
            due = [c for c in alive if (hurry or now >= deadline[c.name]) and c.name not in termed]
            if due:
                why = "stop requested again" if hurry else "still running after SIGINT"
                self.say(f"{why}: {', '.join(c.name for c in due)}: SIGTERM")
                for c in due:
                    self._kill_group(c.proc.pid, signal.SIGTERM)
                    termed.add(c.name)
                    deadline[c.name] = now + self._timeout(c)
            if all(c.name in termed and now >= deadline[c.name] for c in alive):
                break
            self._wake.clear()
            self._wake.wait(POLL_S)
        alive = [c for c in started if c.proc.poll() is None]
        if alive:
            why = "a third stop request" if self._signals >= 3 else "still running after SIGTERM"
            self.say(f"{why}: {', '.join(c.name for c in alive)}: SIGKILL")

    def _summary(self, result: RunResult) -> None:
        lines = ["nodes:"]
        for c in self.children:
            if c.proc is not None:
                lines.append(f"  {c.name}: {exit_description(c.exit_code)}, log {c.log_path}")
        for label, path in result.outputs.items():
            lines.append(f"output {label}: {path}")
        lines.append(f"run directory (logs, generated params{', bag' if result.outputs else ''}): {self.run_dir}")
        self.say("\n".join(lines))


def _group_members(pgid: int) -> list[int]:
    """Pids of the live (not zombie) processes whose process group is pgid, from /proc."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(entry.name))
    return out
