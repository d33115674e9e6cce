#!/usr/bin/env python3
"""End-to-end latency of the spray graph in realtime mode, for the potential field and the baseline, in one run.

    scripts/run.sh python scripts/measure_latency.py [--duration 20] [--rounds 2] [--domain 86]
        [--methods potential_field baseline]

The methods alternate `--rounds` times (A B A B: each round a fresh graph measured for duration/rounds), and
each method's rounds are pooled, so that other tenants' load, which drifts over minutes on a shared machine,
weighs on both alike (one round each gave ratios of 0.73 to 1.85 between the methods' end-to-end medians).
For each method and round: the whole graph starts through the launcher (scripts/launch.py, realtime, record off, its own
ROS_DOMAIN_ID), an in-script rclpy probe subscribes (raw CDR, no deserialization of the images) to the hand image,
the features, the twist and the joint command, and notes per image stamp the wall-clock receive time of each
stage (DDS reception time of the probe's reader). In realtime mode the stamps are wall clock, so the stamp is
the time the image was published. After a warm-up the probe measures for its share of `--duration`, and the CPU use of
every node process (user+sys s per wall s from /proc/<pid>/stat) over the same window. Printed per method:
median, p99 and max of each stage and of the end-to-end latency (image stamp -> joint command received), the
control period (interval between the joint commands answering consecutive images) and the frames that got no
answer; then the ratios of the two methods' medians and the issue's targets (printed, never asserted).

The probe is one more subscriber of the 0.9 MB hand image per frame (one more copy for the simulator's
publisher to send, one more process on the 2 shared cores): the figures include that load; its own CPU use is
printed with the nodes'.

Scenario: the default row with its first leaf at 0.5 m and 10 leaves, so the planner has a crop to pre-position
for, target or spray for most of the window (printed: the share of frames per task state).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
import yaml
from geometry_msgs.msg import TwistStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState

from spray_core.ros import topics
from spray_core.ros.process import child_env
from spray_eval.latency import (
    INTERVALS,
    StageRecorder,
    cpu_seconds,
    cpu_use,
    format_report,
    latency_report,
)
from spray_interfaces.msg import MomentFeatures, SprayTaskState
from spray_sim.lockstep import cdr_header_stamp_ns

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scripts" / "launch.py"
STAGE_TOPICS = {
    "image": (topics.ROOT.HAND_IMAGE, Image),
    "features": (topics.ROOT.FEATURES, MomentFeatures),
    "twist": (topics.ROOT.TWIST_CMD, TwistStamped),
    "command": (topics.ROOT.JOINT_VELOCITY_CMD, JointState),
}
# Reliable like the graph's publishers (a best-effort probe would see fewer images than the nodes do), deep
# enough that the probe never drops a stage while it is busy.
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
TARGETS = {"e2e_median_ms": 5.0, "e2e_p99_ms": 10.0, "rate_hz": 30.0, "pf_overhead": 0.05}


class Probe(Node):
    """Raw subscriptions to the four stages; receive times keyed by the header stamp."""

    def __init__(self, context):
        super().__init__("latency_probe", context=context)
        self.recorder = StageRecorder()
        self.measuring = False
        self.first_command = None
        self.states: collections.Counter = collections.Counter()
        for stage, (topic, cls) in STAGE_TOPICS.items():
            self.create_subscription(cls, topic, self._sink(stage), PROBE_QOS, raw=True)
        self.create_subscription(SprayTaskState, topics.ROOT.TASK_STATE, self._on_state, PROBE_QOS, raw=True)

    def _sink(self, stage: str):
        def on_message(data, info):
            recv = info.get("received_timestamp") or time.time_ns()
            if stage == "command" and self.first_command is None:
                self.first_command = recv
            if self.measuring:
                stamp = cdr_header_stamp_ns(bytes(data))
                self.recorder.note(stage, stamp, recv)
                if stage == "image":
                    self.recorder.note("published", stamp, info.get("source_timestamp") or recv)

        return on_message

    def _on_state(self, data, _info):
        if self.measuring:
            self.states[deserialize_message(bytes(data), SprayTaskState).state] += 1


def variants(compare: str, methods: list, custom=()) -> list[tuple[str, str, list]]:
    """(label, method, extra launcher overrides) of each measured variant; `custom`: "label=over,over" strings
    (potential field)."""
    if custom:
        out = []
        for text in custom:
            label, _, overs = text.partition("=")
            out.append((label, "potential_field", [o for o in overs.split(",") if o]))
        return out
    if compare == "composition":
        return [("composed", "potential_field", ["compose=true"]), ("separate", "potential_field", ["compose=false"])]
    if compare == "executor":
        return [
            (f"{kind} container", "potential_field", ["compose=true", f"container_executor={kind}"])
            for kind in ("events", "single_threaded")
        ]
    return [(m, m, []) for m in methods]


def start_graph(method: str, domain: int, tmp: Path, args, overrides=()) -> tuple[subprocess.Popen, list]:
    scenario = tmp / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"row": {"first_leaf_x": args.first_leaf_x}}))
    argv = [
        sys.executable,
        str(LAUNCH),
        "--quiet",
        "--set",
        "mode=realtime",
        "--set",
        "record=false",
        "--set",
        f"method={method}",
        "--set",
        f"domain_id={domain}",
        "--set",
        f"log_dir={tmp / 'runs'}",
        "--set",
        f"simulator.parameters.num_leaves={args.num_leaves}",
        "--set",
        f"simulator.parameters.scenario_file={scenario}",
    ]
    for item in overrides:
        argv += ["--set", item]
    proc = subprocess.Popen(
        argv, env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return proc, lines


def node_pids(lines: list[str]) -> dict:
    """Process label -> pid from the launcher's "started <name> (pid N) [members]" lines; a container is labelled
    with its nodes ("control[moment_extractor+planner+velocity_driver]")."""
    pids = {}
    for line in list(lines):
        m = re.search(r"\] started (\w+) \(pid (\d+)\)(?: \[([^\]]*)\])?", line)
        if m and m.group(1) not in ("stop_arm", "arm_guard"):  # the guard idles (publishes only on a death)
            members = m.group(3)
            label = f"{m.group(1)}[{'+'.join(x.strip() for x in members.split(','))}]" if members else m.group(1)
            pids[label] = int(m.group(2))
    return pids


def stop_graph(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGINT)  # the launcher stops its nodes (SIGINT, SIGTERM, SIGKILL) and exits
        try:
            proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def sample_cpu(pids: dict) -> dict:
    out = {}
    for name, pid in pids.items():
        try:
            out[name] = cpu_seconds(pid)
        except OSError:
            pass
    return out


def measure(method: str, domain: int, args, overrides=()) -> dict:
    with tempfile.TemporaryDirectory(prefix="spray_latency_") as tmp_name:
        tmp = Path(tmp_name)
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        probe = Probe(context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        proc, lines = start_graph(method, domain, tmp, args, overrides)
        try:
            deadline = time.monotonic() + args.startup_timeout
            while probe.first_command is None:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"{method}: no joint command within {args.startup_timeout} s "
                        f"(launcher exit {proc.poll()}):\n" + "".join(lines[-40:])
                    )
                time.sleep(0.05)
            time.sleep(args.warmup)
            pids = node_pids(lines)
            pids["probe (this script)"] = os.getpid()
            load0 = os.getloadavg()[0]
            cpu0, wall0, t0_ns = sample_cpu(pids), time.monotonic(), time.time_ns()
            probe.measuring = True
            time.sleep(args.duration)
            probe.measuring = False
            cpu1, wall1, t1_ns = sample_cpu(pids), time.monotonic(), time.time_ns()
            load1 = os.getloadavg()[0]
            time.sleep(0.3)  # the answers of the last frames
            alive = proc.poll() is None
        finally:
            stop_graph(proc)
            executor.shutdown(timeout_sec=2.0)
            probe.destroy_node()
            rclpy.shutdown(context=context)
            spinner.join(timeout=2.0)
        if not alive:
            raise RuntimeError(f"{method}: the graph ended during the measurement:\n" + "".join(lines[-40:]))
        frames = {s: f for s, f in probe.recorder.frames().items() if t0_ns <= s <= t1_ns - 200_000_000}
        return {
            "frames": frames,
            "cpu": cpu_use(cpu0, cpu1, wall1 - wall0),
            "wall": wall1 - wall0,
            "states": dict(probe.states),
            "repeats": dict(probe.recorder.repeats),
            "load": (load0, load1),
        }


def merge_rounds(rounds: list[dict]) -> dict:
    """One method's rounds as one measurement: frames pooled (their stamps differ), CPU weighted by wall time,
    counts added, the load's extremes."""
    frames, states, repeats = {}, collections.Counter(), collections.Counter()
    cpu, wall = collections.defaultdict(float), 0.0
    for r in rounds:
        frames.update(r["frames"])
        states.update(r["states"])
        repeats.update(r["repeats"])
        for name, use in r["cpu"].items():
            cpu[name] += use * r["wall"]
        wall += r["wall"]
    loads = [x for r in rounds for x in r["load"]]
    return {
        "report": latency_report(frames, 1.0 / TARGETS["rate_hz"]),
        "cpu": {name: total / wall for name, total in cpu.items()},
        "states": dict(states),
        "repeats": dict(repeats),
        "load": (min(loads), max(loads)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="+", default=["potential_field", "baseline"])
    ap.add_argument(
        "--compare",
        choices=("methods", "composition", "executor"),
        default="methods",
        help="methods: the --methods in the default graph; composition: the potential field with the "
        "control chain composed in one process and with a process per node; executor: the "
        "container with rclpy's EventsExecutor and with its SingleThreadedExecutor",
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL=SET,SET",
        help="instead of --compare: a variant of the potential field with these launcher overrides "
        "(repeat; e.g. --variant composed=compose=true --variant separate=compose=false)",
    )
    ap.add_argument("--duration", type=float, default=20.0, help="measured wall seconds per variant (all rounds)")
    ap.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="alternate the variants this many times (A B A B ...), duration/rounds each, so that a "
        "change of the machine's load between them affects both",
    )
    ap.add_argument("--warmup", type=float, default=3.0, help="s after the first joint command before measuring")
    ap.add_argument("--domain", type=int, default=86, help="ROS_DOMAIN_ID of the graphs and the probe")
    ap.add_argument("--num-leaves", type=int, default=10)
    ap.add_argument("--first-leaf-x", type=float, default=0.5, help="m, odom x of the first leaf")
    ap.add_argument("--startup-timeout", type=float, default=60.0)
    args = ap.parse_args(argv)

    if args.rounds < 1 or args.duration <= 0:
        ap.error("--rounds must be >= 1 and --duration > 0")
    per_round = argparse.Namespace(**{**vars(args), "duration": args.duration / args.rounds})
    todo = variants(args.compare, args.methods, args.variant)
    rounds: dict = {label: [] for label, _, _ in todo}
    for k in range(args.rounds):
        for label, method, overrides in todo:
            print(
                f"-- round {k + 1}/{args.rounds}: {label} ({method}{', ' if overrides else ''}"
                f"{', '.join(overrides)}), realtime graph, ROS_DOMAIN_ID {args.domain}, "
                f"{per_round.duration:g} s measured",
                flush=True,
            )
            rounds[label].append(measure(method, args.domain, per_round, overrides))
    results = {}
    for label, _, _ in todo:
        print(f"== {label}: {args.rounds} rounds, {args.duration:g} s measured in all", flush=True)
        results[label] = res = merge_rounds(rounds[label])
        print(format_report(label, res["report"]))
        total = sum(res["states"].values()) or 1
        print("  task states: " + ", ".join(f"{k} {v / total:.0%}" for k, v in sorted(res["states"].items())))
        print("  CPU (user+sys s per wall s): " + ", ".join(f"{k} {v:.2f}" for k, v in res["cpu"].items()))
        print(
            f"  machine load average (1 min, 2 cores shared): {res['load'][0]:.1f} to {res['load'][1]:.1f} "
            "at the rounds' starts and ends"
        )
        print(
            f"  repeated receives per stage (driver timer re-publishing the last stamp): {res['repeats']}", flush=True
        )

    print(
        "\nThe probe subscribes to the hand image too: one more 0.9 MB copy per frame and one more process on "
        "the shared cores, included in these figures."
    )
    if len(results) == 2:
        (la, ra), (lb, rb) = results.items()
        print(f"ratio of medians {la} / {lb}:")
        for name, _, _ in INTERVALS:
            a, b = ra["report"].intervals[name]["median_ms"], rb["report"].intervals[name]["median_ms"]
            print(f"  {name:16s} {a:7.2f} / {b:7.2f} ms = {a / b:.3f}")
        for proc in ra["cpu"]:
            if proc in rb["cpu"] and proc.split("[")[0] in ("planner", "control") and rb["cpu"][proc] > 0:
                print(
                    f"  {proc} CPU {ra['cpu'][proc]:7.3f} / {rb['cpu'][proc]:7.3f}    = "
                    f"{ra['cpu'][proc] / rb['cpu'][proc]:.3f}"
                )
        if args.compare != "methods" or args.variant:
            total = {
                label: sum(v for k, v in r["cpu"].items() if not k.startswith("probe")) for label, r in results.items()
            }
            print(f"  graph CPU (every node)  {total[la]:7.3f} / {total[lb]:7.3f}    = {total[la] / total[lb]:.3f}")
    print("\ntargets (issue 'Close the loop'): end-to-end median < 5 ms, p99 < 10 ms at 30 Hz, PF overhead < 5 %")
    for method, res in results.items():
        r = res["report"]
        e2e, per = r.intervals["end_to_end"], r.period
        print(
            f"  {method}: median {e2e['median_ms']:.2f} ms {'met' if e2e['median_ms'] < 5 else 'NOT met'}; "
            f"p99 {e2e['p99_ms']:.2f} ms {'met' if e2e['p99_ms'] < 10 else 'NOT met'}; control period median "
            f"{per['median_ms']:.2f} ms ({1e3 / per['median_ms']:.1f} Hz), {r.unanswered} of {r.images} frames "
            "unanswered"
        )
    if "potential_field" in results and "baseline" in results:
        a = results["potential_field"]["report"].intervals["end_to_end"]["median_ms"]
        b = results["baseline"]["report"].intervals["end_to_end"]["median_ms"]
        overhead = a / b - 1.0
        print(
            f"  PF overhead (end-to-end median): {overhead:+.1%} "
            f"{'met' if overhead < TARGETS['pf_overhead'] else 'NOT met'}"
        )
        a = results["potential_field"]["report"].intervals["features->twist"]["median_ms"]
        b = results["baseline"]["report"].intervals["features->twist"]["median_ms"]
        print(f"  PF overhead (planner stage features->twist, median): {a / b - 1.0:+.1%}")
    cores = os.cpu_count() or 1
    worst = max(max(res["load"]) for res in results.values())
    if worst > cores:
        print(
            f"\nWARNING: load average up to {worst:.1f} on {cores} cores during the measurement: the figures "
            "measure the contention with other processes (the simulator falls behind the wall clock, queues "
            "fill, frames are dropped), not the graph alone"
            + (
                ", and the variants did not run under the same load"
                if args.rounds < 2
                else f"; the variants alternated in {args.rounds} rounds, so the load weighed on both, but not alike"
            )
            + ". Rerun on a quiet machine before judging the targets."
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
