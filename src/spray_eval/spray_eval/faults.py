"""Fault injection on the running graph, and what the arm did: the stop-time figures of issue 14.

    python -m spray_eval.faults [--faults NAME ...] [--domain 91]      # the table of docs/RESULTS.md §6

Two launchers share one ROS domain, as a robot and its control computer do: the *robot* runs the simulator alone
(the arm, its cameras and their watchdogs), the *control computer* the rest of the shipped graph (the arm guard,
the control chain, the scene localizer; no evaluator, no recorder). Lockstep, so the figures do not depend on the
machine's load. Mid-spray (0.15 s of sim time after the nozzle opened) the fault is injected into the control
computer: a process killed (SIGKILL) or hung (SIGSTOP, then SIGCONT), its launcher killed, or an input fed to the
driver (an implausible twist, a twist answering an old frame). A monitor in this process records the simulator's
/sim/truth/events (its watchdog stops, halts, the arm at rest, the nozzle's openings and closings, in sim time),
/joint_states and the joint commands, and what the control computer's launcher printed.

The figures (sim time):
- last valid command: the effective time of the last joint command the driver sent before the stop (its stamp, the
  frame it answers, + one frame period + 10 ms: the lockstep latency model);
- decelerating after: from then to the first stop acting on the arm (its watchdog, a halt by the simulator, or the
  first zero command of the arm guard or the driver taking effect): the target is at most 50 ms;
- at rest after: from that stop to the arm at rest (every joint below 0.01 rad/s), beside the arm's braking time
  from its velocity then (`ArmDynamics.braking_time`, the arm model's own): the target is braking time + 50 ms;
- nozzle closed after: from the last valid command to the valve closing (if it was open): the target is 50 ms. The
  last valid command is then the later of the last joint command's and the last nozzle command's effect (the
  simulator's closing event says when that took effect), up to a frame after the joint command's: the planner
  refreshes the nozzle between frames, and in lockstep a refresh sent after the last frame's answer acts with the
  next frame.
A hung process that comes back (SIGCONT) before the arm was at rest ends the braking early: the figure is then the
time to its first command acting ("resumed"), within the same bound.
A fault after which the arm need not stop (an input rejected, the run going on) reports whether it went on (the
driver commanding motion for a later frame) and whether the rejected input ever moved the arm. The driver keeps
only the newest twist, so the planner's next one can supersede the input before the driver reads it: the input is
fed again until the driver's status counts it (how often is in the table).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from spray_core.arm_model import QD_MAX
from spray_core.ros import qos, topics
from spray_core.ros.conversions import array_to_twist_stamped, ns_to_stamp, stamp_to_ns
from spray_core.ros.process import child_env, stop_process

ROOT = Path(os.environ["SPRAY_ROOT"]) if os.environ.get("SPRAY_ROOT") else Path(__file__).resolve().parents[3]
FRAME = 1.0 / 30.0
LATENCY = FRAME + 0.010  # the lockstep latency model: a command acts a frame + 10 ms after its frame
SPRAY_DELAY = 0.15  # s of sim time after the nozzle opened at which the fault is injected
TARGET_S = 0.05
INPUT_SENDS = 10  # an input fault's twist fed at most this often (run_fault: the driver keeps the newest twist)


@dataclass(frozen=True)
class Fault:
    name: str
    target: str  # a process of the control computer ("control", "planner", ...), "launcher", or "driver input"
    action: str  # kill | stop | twist_implausible | twist_stale
    compose: bool = True  # the shipped composition (the control chain in one process) or a process per node
    stop_s: float = 2.0  # wall s a stopped process stays stopped
    stops_arm: bool = True  # the arm must come to a stop (else: the run goes on)


FAULTS = (
    Fault("control chain killed", "control", "kill"),
    Fault("control chain hung 2 s", "control", "stop"),
    Fault("driver killed", "velocity_driver", "kill", compose=False),
    Fault("planner killed", "planner", "kill", compose=False),
    Fault("moment extractor killed", "moment_extractor", "kill", compose=False),
    Fault("scene localizer killed", "scene_localizer", "kill"),
    Fault("launcher killed", "launcher", "kill"),
    Fault("implausible twist (1e6 m/s) fed to the driver", "driver input", "twist_implausible", stops_arm=False),
    Fault("twist answering a frame 0.3 s old fed to the driver", "driver input", "twist_stale", stops_arm=False),
)


@dataclass
class FaultResult:
    fault: Fault
    injected_at: float  # sim s
    nozzle_open_at_fault: bool
    last_valid: float | None = None  # sim s: the effective time of the last valid command
    decelerating: float | None = None  # sim s: the first stop acting on the arm
    decel_cause: str = ""
    rest: float | None = None
    resumed: float | None = None  # sim s: a hung chain came back (its next moving command acted) before the rest
    braking_time: float | None = None
    nozzle_closed: float | None = None
    nozzle_last_command: float | None = None  # sim s: the last nozzle command before the closing took effect
    went_on: bool | None = None  # faults that need no stop: the arm kept being commanded
    rejected: bool | None = None  # ... the driver counted the bad input (rejected or late)
    moved_by_bad_input: bool | None = None  # ... a command carried the bad input's stamp and moved the arm
    input_sends: int = 1  # ... times the input was fed until the driver counted it (INPUT_SENDS at most)
    launcher_report: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def decel_after(self) -> float | None:
        return None if None in (self.decelerating, self.last_valid) else self.decelerating - self.last_valid

    @property
    def rest_after(self) -> float | None:
        """s from the stop to the arm at rest, or to the chain coming back while the arm was still braking."""
        end = (
            self.rest if self.resumed is None or (self.rest is not None and self.rest < self.resumed) else self.resumed
        )
        return None if None in (end, self.decelerating) else end - self.decelerating

    @property
    def nozzle_after(self) -> float | None:
        if None in (self.nozzle_closed, self.last_valid):
            return None
        # a nozzle refresh counts up to one frame after the last joint command (it answers no later frame): a
        # planner spraying on without frames is not excused
        last_nozzle = min(self.nozzle_last_command or self.last_valid, self.last_valid + FRAME)
        return self.nozzle_closed - max(self.last_valid, last_nozzle)

    def problems(self) -> list[str]:
        """What breaks the targets ([] when the fault was handled as required)."""
        out = []
        if not self.fault.stops_arm:
            if not self.went_on:
                out.append("the run did not go on")
            if not self.rejected:
                out.append("the driver did not count the input as rejected or late")
            if self.moved_by_bad_input:
                out.append("the rejected input moved the arm")
            return out
        if self.decel_after is None or self.decel_after > TARGET_S + 1e-9:
            out.append(f"decelerating after {self.decel_after} s (target {TARGET_S} s)")
        if self.rest_after is None or self.rest_after > (self.braking_time or 0.0) + TARGET_S + 1e-9:
            out.append(f"at rest after {self.rest_after} s (braking time {self.braking_time} s + {TARGET_S} s)")
        if self.nozzle_open_at_fault and (self.nozzle_after is None or self.nozzle_after > TARGET_S + 1e-9):
            out.append(f"nozzle closed after {self.nozzle_after} s (target {TARGET_S} s)")
        return out


class Monitor(Node):
    """The simulator's events, the joint states and commands, the clock; and a twist publisher for input faults."""

    def __init__(self, context):
        super().__init__("fault_monitor", context=context)
        self.lock = threading.Lock()
        self.events: list[tuple[str, float]] = []  # (kind, sim s)
        self.nozzle_last_command: dict[float, float] = {}  # a closing's sim s -> its last open command's effect
        self.joints: list[tuple[float, np.ndarray]] = []  # (stamp s, velocities)
        # (wall receipt, stamp s, velocities, sim clock at receipt)
        self.commands: list[tuple[float, float, np.ndarray, float]] = []
        self.clock = 0.0
        self.driver_counts: dict = {}  # the driver's rejected_twists and late_twists (its status)
        deep = qos.AUDIT_QOS
        self.create_subscription(DiagnosticArray, topics.truth_topic("events"), self._on_event, deep)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joints, deep)
        self.create_subscription(JointState, topics.JOINT_VELOCITY_CMD, self._on_command, deep)
        self.create_subscription(Clock, topics.CLOCK, self._on_clock, qos.CLOCK_QOS)
        self.create_subscription(DiagnosticStatus, topics.DRIVER_STATUS, self._on_driver, qos.COMMAND_QOS)
        self.twist_pub = self.create_publisher(TwistStamped, topics.TWIST_CMD, qos.COMMAND_QOS)

    def _on_event(self, msg: DiagnosticArray) -> None:
        with self.lock:
            t = stamp_to_ns(msg.header.stamp) * 1e-9
            self.events.append((msg.header.frame_id, t))
            values = {kv.key: kv.value for status in msg.status for kv in status.values}
            if msg.header.frame_id == "nozzle_closed" and values.get("last_command_s"):
                self.nozzle_last_command[t] = float(values["last_command_s"])

    def _on_joints(self, msg: JointState) -> None:
        with self.lock:
            self.joints.append((stamp_to_ns(msg.header.stamp) * 1e-9, np.array(msg.velocity, float)))

    def _on_command(self, msg: JointState) -> None:
        with self.lock:
            self.commands.append(
                (time.monotonic(), stamp_to_ns(msg.header.stamp) * 1e-9, np.array(msg.velocity, float), self.clock)
            )

    def _on_clock(self, msg: Clock) -> None:
        self.clock = max(self.clock, stamp_to_ns(msg.clock) * 1e-9)

    def _on_driver(self, msg: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        for key in ("rejected_twists", "late_twists"):
            try:
                self.driver_counts[key] = max(self.driver_counts.get(key, 0), int(values[key]))
            except (KeyError, ValueError):
                pass

    def input_counted(self) -> bool:
        """The driver's status counts a rejected or late twist more than before the input was fed."""
        before = getattr(self, "counts_before", {})
        return any(self.driver_counts.get(k, 0) > before.get(k, 0) for k in ("rejected_twists", "late_twists"))

    def moving_command_after(self, wall: float, stamp: float) -> bool:
        """A command received after `wall` (monotonic s), answering a frame after `stamp` (sim s), that moves."""
        with self.lock:
            return any(c[0] >= wall and c[1] > stamp and np.any(c[2]) for c in self.commands)

    def command_count(self) -> int:
        with self.lock:
            return len(self.commands)

    def nozzle_open(self) -> bool:
        with self.lock:
            states = [k for k, _ in self.events if k in ("nozzle_open", "nozzle_closed")]
        return bool(states) and states[-1] == "nozzle_open"


class Launcher:
    """One scripts/launch.py process; its console lines kept; the pid of each of its children parsed from them.

    `env`: the launcher's environment (default `child_env(domain)`: localhost discovery, the shipped profile);
    `prefix`: a command the launcher runs under, e.g. `["ip", "netns", "exec", "ns"]` (spray_eval.multi_host: a
    host per network namespace; it must exec the launcher, so that `proc` is the launcher itself)."""

    def __init__(
        self, overrides: list[str], domain: int, log_dir: Path, env: dict | None = None, prefix: Sequence[str] = ()
    ):
        argv = [
            *prefix,
            sys.executable,
            str(_launch_script()),
            "--set",
            f"domain_id={domain}",
            "--set",
            f"log_dir={log_dir}",
        ]
        for o in overrides:
            argv += ["--set", o]
        self.proc = subprocess.Popen(
            argv,
            env=child_env(domain) if env is None else env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.reader.start()

    def pid(self, name: str) -> int | None:
        for line in list(self.lines):
            m = re.search(rf"\[launch\] started {re.escape(name)} \(pid (\d+)\)", line)
            if m:
                return int(m.group(1))
        return None

    def stop(self, timeout: float = 20.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                stop_process(self.proc, timeout=5.0)
        self.reader.join(timeout=2.0)


def _launch_script() -> Path:
    for base in [ROOT, Path.cwd()]:
        if base is not None and (base / "scripts" / "launch.py").is_file():
            return base / "scripts" / "launch.py"
    raise FileNotFoundError("scripts/launch.py not found (run from the repository)")


CONTROL_OFF = ("arm_guard", "velocity_driver", "planner", "moment_extractor", "scene_localizer")


def run_fault(fault: Fault, domain: int, work_dir: Path, seed: int = 1, timeout: float = 120.0) -> FaultResult:
    """Inject `fault` mid-spray (module docstring) and measure what the arm did."""
    work_dir.mkdir(parents=True, exist_ok=True)
    scenario = work_dir / "scenario.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "row": {"first_leaf_x": 0.7, "num_leaves": 3},
                "platform": {"speed_profile": {"type": "constant", "speed": 0.15}},
            }
        )
    )
    common = ["mode=lockstep", "record=false", "evaluator.enabled=false", f"compose={str(fault.compose).lower()}"]
    robot = Launcher(
        common
        + [f"{n}.enabled=false" for n in CONTROL_OFF]
        + [
            f"simulator.parameters.scenario_file={scenario}",
            f"simulator.parameters.seed={seed}",
            "simulator.parameters.startup_wait_for_nodes=['']",
            "simulator.parameters.lockstep_timeout=0.5",
            "simulator.parameters.startup_timeout=30.0",
        ],
        domain,
        work_dir / "robot",
    )
    control = Launcher(common + ["simulator.enabled=false"], domain, work_dir / "control")
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    mon = Monitor(context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(mon)
    stopped_pid = None
    try:
        deadline = time.monotonic() + timeout
        opened = None

        def spin_until(cond, limit):
            end = min(deadline, time.monotonic() + limit)
            while time.monotonic() < end and not cond():
                ex.spin_once(timeout_sec=0.01)
            return cond()

        # the driver's commands reaching the monitor first: the spray can start before its subscription matched
        # the control computer's driver (discovery under load), and a fault injected then has no last valid
        # command to measure from (seen: only the arm guard's zero commands recorded)
        if not spin_until(lambda: mon.command_count() > 0, timeout):
            raise RuntimeError(
                "the monitor never received a joint command\n"
                + "".join(control.lines[-30:])
                + "".join(robot.lines[-30:])
            )
        if not fault.stops_arm:
            # an input fed to the driver: its subscription matched both ways before the spray, not just before the
            # injection (a sample sent while the reader has not yet matched the writer is dropped: seen)
            spin_until(lambda: _driver_matched(mon), 10.0)
            spin_until(lambda: False, 0.5)
        if not spin_until(mon.nozzle_open, timeout):
            raise RuntimeError(
                "the nozzle never opened: no spray to inject the fault into\n"
                + "".join(control.lines[-30:])
                + "".join(robot.lines[-30:])
            )
        opened = mon.clock
        spin_until(lambda: mon.clock >= opened + SPRAY_DELAY, 10.0)
        injected_at, nozzle_at_fault = mon.clock, mon.nozzle_open()
        injected_wall = time.monotonic()
        stopped_pid = _inject(fault, control, mon)
        result = FaultResult(fault, injected_at, nozzle_at_fault)
        if not fault.stops_arm:
            # the driver keeps only the newest twist (depth 1: after a stall it goes to the newest frame), so the
            # planner's next twist can supersede the input before the driver reads it (seen): fed again, the
            # same message, until the driver's status counts it (at most INPUT_SENDS times)
            while not spin_until(mon.input_counted, 0.2) and result.input_sends < INPUT_SENDS:
                mon.twist_pub.publish(mon.bad_input)
                result.input_sends += 1
        if fault.action == "stop":
            spin_until(lambda: False, fault.stop_s)
            if stopped_pid:
                _signal(stopped_pid, signal.SIGCONT)
            stopped_pid = None
        if fault.stops_arm:
            spin_until(lambda: _stopped(mon, injected_at), 15.0)
        else:  # the run going on: the driver commanding motion for a frame after the fault
            spin_until(lambda: mon.moving_command_after(injected_wall, injected_at), 15.0)
        spin_until(lambda: False, 1.0)  # what follows the stop: the rest, the launcher's report
        _measure(result, mon, injected_wall)
    finally:
        if stopped_pid:
            _signal(stopped_pid, signal.SIGCONT)
        control.stop()
        robot.stop()
        for launcher in (control, robot):
            result.notes += _reap_orphans(launcher, work_dir)
        ex.shutdown()
        mon.destroy_node()
        rclpy.shutdown(context=context)
    result.launcher_report = [
        ln.rstrip()
        for ln in control.lines
        if "ERROR" in ln or "died" in ln or "stop" in ln.lower() and "[launch]" in ln
    ][:6]
    return result


def _reap_orphans(launcher: Launcher, work_dir: Path, timeout: float = 5.0) -> list[str]:
    """Stop what outlived its launcher: every process it started that is still running from this run's directory
    (its command line names `work_dir`: no reused pid), SIGTERM then SIGKILL. With the launcher killed its children
    get their death signal; one that does not end on it would stay on the ROS domain, a ghost in later runs (seen
    once: the control chain's container, sleeping, after "launcher killed"). Returns what was stopped, as notes."""
    out = []
    for line in list(launcher.lines):
        m = re.search(r"\[launch\] started (\S+) \(pid (\d+)\)", line)
        if not m:
            continue
        name, pid = m.group(1), int(m.group(2))
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue  # gone
        if str(work_dir) not in cmdline:
            continue
        _signal(pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        if Path(f"/proc/{pid}").exists():
            _signal(pid, signal.SIGKILL)
        out.append(f"{name} (pid {pid}) outlived its launcher: stopped")
    return out


def _signal(pid: int, sig) -> None:
    try:
        import os

        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def _inject(fault: Fault, control: Launcher, mon: Monitor) -> int | None:
    if fault.action in ("kill", "stop"):
        pid = control.proc.pid if fault.target == "launcher" else control.pid(fault.target)
        if pid is None:
            raise RuntimeError(f"no process {fault.target!r} in the control computer's launcher output")
        _signal(pid, signal.SIGKILL if fault.action == "kill" else signal.SIGSTOP)
        return pid if fault.action == "stop" else None
    # the driver's twist subscription matched (run_fault waited for it before the spray), or the input would be
    # lost on the way and its rejection never counted. Not any subscriber: the simulator's lockstep acks read the
    # twists too, and one matched reader was seen to be that one alone
    if not _driver_matched(mon):
        raise RuntimeError(f"the driver's {topics.TWIST_CMD} subscription not matched in 10 s: the input cannot be fed")
    mon.counts_before = dict(mon.driver_counts)
    now_ns = int(round(mon.clock * 1e9))
    if fault.action == "twist_implausible":
        twist, stamp = np.array([1e6, 0.0, 0.0, 0.0, 0.0, 0.0]), now_ns
    else:  # twist_stale: a plausible, large twist answering a frame 0.3 s old
        twist, stamp = np.array([0.3, 0.3, 0.0, 0.0, 0.0, 0.0]), now_ns - 300_000_000
    mon.bad_input = array_to_twist_stamped(twist, ns_to_stamp(stamp), topics.HAND_CAMERA_OPTICAL)
    mon.twist_pub.publish(mon.bad_input)
    mon.bad_stamp = stamp * 1e-9
    return None


def _driver_matched(mon: Monitor) -> bool:
    """The driver subscribes the twists, and every subscription the graph lists is matched by the monitor's
    publisher."""
    infos = mon.get_subscriptions_info_by_topic(topics.TWIST_CMD)
    from spray_arm_driver.driver_node import NODE_NAME as DRIVER

    has_driver = any(i.node_name == DRIVER for i in infos)
    return has_driver and mon.twist_pub.get_subscription_count() >= len(infos)


def _stopped(mon: Monitor, after: float) -> bool:
    with mon.lock:
        return any(k == "arm_rest" and t > after for k, t in mon.events)


def _measure(result: FaultResult, mon: Monitor, injected_wall: float) -> None:
    from spray_sim.arm_dynamics import ArmDynamics

    with mon.lock:
        events, joints, commands = list(mon.events), list(mon.joints), list(mon.commands)
    t0 = result.injected_at
    if not result.fault.stops_arm:
        # the driver went on commanding motion for frames after the fault (mid-spray it tracks the leaf for
        # 0.35 s more; after that the arm may rest until the next leaf, or the row may be done)
        result.went_on = mon.moving_command_after(injected_wall, t0)
        result.rejected = mon.input_counted()
        # the stale twist's stamp is its own (no other message answers that frame any more); the implausible
        # one shares its frame with the planner's twist, so a command beyond the joints' limits would tell
        bad = getattr(mon, "bad_stamp", None)
        if result.fault.action == "twist_stale":
            # only commands received after the injection: 0.3 s is 9 frame periods, so in lockstep the bad stamp
            # is an old frame's, whose own (valid) command came before the fault (once counted against it)
            result.moved_by_bad_input = any(
                abs(c[1] - bad) < 1e-6 and np.any(c[2]) and c[0] >= injected_wall for c in commands
            )
        else:
            result.moved_by_bad_input = any(np.any(np.abs(c[2]) > QD_MAX + 1e-9) for c in commands)
        return
    # the stop: the first event acting on the arm after the fault, or the first zero command taking effect
    stops = [(t, k) for k, t in events if k in ("arm_watchdog", "arm_halt") and t >= t0 - LATENCY]
    moving = [c for c in commands if np.any(c[2])]
    zero_after = [c for c in commands if not np.any(c[2]) and c[1] >= t0 - FRAME]
    if zero_after:
        stops.append((zero_after[0][1] + LATENCY, "zero command"))
    last = [c for c in moving if c[1] + LATENCY <= min((t for t, _ in stops), default=np.inf)]
    if last:
        result.last_valid = max(c[1] for c in last) + LATENCY
    if stops:
        result.decelerating, result.decel_cause = min(stops)
    rests = [t for k, t in events if k == "arm_rest" and result.decelerating is not None and t >= result.decelerating]
    result.rest = min(rests) if rests else None
    if result.decelerating is not None and result.last_valid is not None:
        # a late command acts when it arrives (the simulator's clock then), not at its stamp's effective time
        back = [max(c[1] + LATENCY, c[3]) for c in moving if c[1] + LATENCY > result.last_valid + 1e-9]
        result.resumed = min(back) if back else None
    if result.decelerating is not None and joints:
        qd = min(joints, key=lambda j: abs(j[0] - result.decelerating))[1]
        result.braking_time = ArmDynamics(np.zeros(4)).braking_time(qd)
    closes = [t for k, t in events if k == "nozzle_closed" and t >= t0 - LATENCY]
    result.nozzle_closed = min(closes) if closes else None
    if closes:
        result.nozzle_last_command = mon.nozzle_last_command.get(result.nozzle_closed)


def format_table(results: list[FaultResult]) -> str:
    def ms(v):
        return "–" if v is None else f"{v * 1e3:.0f} ms".replace("-0 ms", "0 ms")

    rows = [
        "| fault | decelerating after | at rest after (braking time) | nozzle closed after | launcher | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        if r.fault.stops_arm:
            dec = f"{ms(r.decel_after)} ({r.decel_cause.replace('_', ' ')})"
            came_back = r.resumed is not None and (r.rest is None or r.resumed < r.rest)
            rest = f"{ms(r.rest_after)}{' (resumed while braking)' if came_back else ''} ({ms(r.braking_time)})"
            noz = ms(r.nozzle_after) if r.nozzle_open_at_fault else "(closed)"
        else:
            dec = "no stop needed: " + ("the run went on" if r.went_on else "the run STOPPED")
            rest, noz = "–", "(spraying went on)" if r.nozzle_open_at_fault else "–"
            if r.input_sends > 1:  # superseded by the planner's newer twist before the driver read it
                dec += f"; fed {r.input_sends} times"
            if r.moved_by_bad_input:
                dec += "; the input MOVED the arm"
        report = "; ".join(re.sub(r"^\[launch\] ", "", ln) for ln in r.launcher_report[:1])[:90] or "–"
        verdict = "ok" if not r.problems() else "FAILED: " + "; ".join(r.problems())
        rows.append(f"| {r.fault.name} | {dec} | {rest} | {noz} | {report} | {verdict} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--faults", nargs="*", default=None, help="names (substrings) of the faults to run (all)")
    ap.add_argument("--domain", type=int, default=91)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="", help="work directory (default: a temporary one)")
    args = ap.parse_args(argv)
    faults = [f for f in FAULTS if args.faults is None or any(s in f.name for s in args.faults)]
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="faults_"))
    results = []
    for i, fault in enumerate(faults):
        print(f"[{i + 1}/{len(faults)}] {fault.name} ...", flush=True)
        r = run_fault(fault, args.domain, work / f"{i:02d}", seed=args.seed)
        results.append(r)
        print("    " + ("ok" if not r.problems() else "; ".join(r.problems())), flush=True)
    print(format_table(results))
    return 0 if all(not r.problems() for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
