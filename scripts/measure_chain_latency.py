#!/usr/bin/env python3
"""The control chain's own latency, with no simulator competing: the chain (moment extractor, planner, driver, as
the shipped graph composes them) fed by a player from a recorded run; publication of each hand image -> arrival of
the first joint command answering it.

    scripts/run.sh python scripts/measure_chain_latency.py [--bag out/runs/<run>/bag] [--seconds 20]
        [--rounds 2] [--set planner.servo_gain=12 ...] [--domain 94] [--hand-encodings rgb8,bayer_rggb8]

Without --bag a short lockstep spray run is recorded first, one per `--hand-encodings` (rgb8, the shipped camera;
bayer_rggb8, a machine-vision camera's raw mosaic: a third of the bytes; rounds alternate between them) (3 leaves;
the hand camera, its camera_info, the joint states, the crops and the platform velocity are what the chain reads).
The chain runs under the shipped launcher (`scripts/launch.py`, realtime mode, every node but the control chain
disabled), as in the realtime graph. The player is this script: `--window` s of the bag held in memory
(decompressing the bag's chunks, camera frames of both cameras, while playing held the replay to 6 frames a second),
paced by the messages' own stamps (sim time; the recorder's log time runs at the recording's real-time factor) and
published with every stamp moved to the wall clock (the window looped, shifted by its length each time, so time only
goes forward), as the realtime simulator stamps them. The player notes the wall time at which it published each hand
image (keyed by its stamp); a probe in this process subscribes to the small messages only: the features, the twists,
the joint commands (their DDS reception times). Rounds run a fresh chain each (its own launcher); the figures pool
the rounds. The bag's joint states do not answer this chain's commands (open loop), but the chain does what it does
on the robot: segment, plan, map.

Printed: median, p99 and max of publication -> command, per stage (publication -> features -> twist -> command),
the frames without an answer, the CPU of the chain's process, and the load average (2 shared cores: compare the
figures of one run only).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from spray_bag.player import BagPlayer, PlayOptions
from spray_bag.reader import Bag
from spray_core.ros import topics
from spray_core.ros.process import child_env, stop_process
from spray_eval.latency import cpu_seconds
from spray_interfaces.msg import MomentFeatures
from spray_sim.lockstep import cdr_header_stamp_ns

ROOT = Path(__file__).resolve().parents[1]
CHAIN_INPUTS = [
    topics.ROOT.HAND_IMAGE,
    topics.ROOT.HAND_INFO,
    topics.ROOT.JOINT_STATES,
    topics.CROPS,
    topics.PLATFORM_VELOCITY,
]
OTHERS_OFF = ["simulator", "scene_localizer", "evaluator", "arm_guard"]
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
TARGETS = {"median_ms": 3.0, "p99_ms": 10.0}


def record_bag(out: Path, domain: int, hand_encoding: str = "rgb8") -> Path:
    """A short lockstep spray run with every topic recorded (the hand camera in `hand_encoding`); returns its bag
    directory."""
    argv = [
        sys.executable,
        "-m",
        "spray_eval.spray_run",
        "--leaves",
        "3",
        "--seed",
        "1",
        "--domain",
        str(domain),
        "--out",
        str(out),
        "--no-plots",
        "--scenario-set",
        "row.first_leaf_x=0.7",
        "--set",  # raw images: the chain is fed the recorded sensor_msgs/Image bytes (the graph records JPEG)
        "record_options.images=[--image-format, raw]",
        "--set",
        f"simulator.hand_encoding={hand_encoding}",
    ]
    subprocess.run(argv, env=child_env(domain), check=True, capture_output=True, text=True, timeout=600)
    bags = sorted(out.glob("*_spray_run*/bag"))
    if not bags:
        raise SystemExit(f"no bag recorded in {out}")
    return bags[-1]


class Probe(Node):
    """The joint commands (and, small as they are, the features and twists between: the stages) by image stamp."""

    def __init__(self, context):
        super().__init__("chain_latency_probe", context=context)
        self.lock = threading.Lock()
        self.stages: dict[str, dict[int, int]] = {"features": {}, "twist": {}, "command": {}}
        self.commands = self.stages["command"]  # image stamp -> first reception (ns, wall)
        for stage, (topic, cls) in {
            "features": (topics.ROOT.FEATURES, MomentFeatures),
            "twist": (topics.ROOT.TWIST_CMD, TwistStamped),
            "command": (topics.ROOT.JOINT_VELOCITY_CMD, JointState),
        }.items():
            self.create_subscription(cls, topic, self._sink(stage), PROBE_QOS, raw=True)
        self.statuses: collections.Counter = collections.Counter()  # the driver's status and reason, in short
        self.create_subscription(DiagnosticStatus, topics.ROOT.DRIVER_STATUS, self._on_status, PROBE_QOS)

    def _on_status(self, msg) -> None:
        reason = next((kv.value for kv in msg.values if kv.key == "reason"), "")
        self.statuses[(msg.message, re.sub(r"[0-9.]+", "N", reason)[:60])] += 1

    def _sink(self, stage: str):
        def on_message(data, info) -> None:
            stamp = cdr_header_stamp_ns(bytes(data))
            with self.lock:
                self.stages[stage].setdefault(stamp, info.get("received_timestamp") or time.time_ns())

        return on_message


def chain_process_pid(lines: list[str]) -> int | None:
    for line in lines:
        if "[launch] started control (pid " in line:
            return int(line.split("(pid ")[1].split(")")[0])
    return None


def load_window(bag_path: Path, seconds: float) -> list[tuple[int, str, bytes]]:
    """(time ns, topic, bytes) of the chain's inputs over `seconds` of sim time from the bag's first hand image.

    Paced by the messages' own stamps (sim time: the simulator's clock), not by the recorder's log time, which in
    a lockstep recording runs at the recording's real-time factor: the frames then come at 30 Hz as on the
    robot. Every input starts with its stamp (a std_msgs/Header, or the Clock's time)."""
    bag = Bag(bag_path)
    try:
        out, first = [], None
        for m in bag.messages([t for t in CHAIN_INPUTS if t != topics.CLOCK]):
            stamp = cdr_header_stamp_ns(bytes(m.data))
            if first is None:
                if m.topic != topics.ROOT.HAND_IMAGE:
                    continue
                first = stamp
            if stamp < first:
                continue
            if stamp - first > seconds * 1e9:
                break
            out.append((stamp - first, m.topic, restamped(bytes(m.data), -first)))  # stamps from 0
    finally:
        bag.close()
    if not out:
        raise SystemExit(f"{bag_path}: no hand images")
    return sorted(out, key=lambda item: item[0])  # stable: a frame's camera_info before its image, as recorded


def restamped(data: bytes, shift_ns: int) -> bytes:
    """The CDR message with the stamp at its start (a std_msgs/Header, or a Clock's time) shifted by shift_ns."""
    fmt = "<iI" if data[1] & 0x01 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    total = sec * 1_000_000_000 + nsec + shift_ns
    buf = bytearray(data)
    struct.pack_into(fmt, buf, 4, total // 1_000_000_000, total % 1_000_000_000)
    return bytes(buf)


class Replay(threading.Thread):
    """Publishes the window at its recorded pace, looped with the stamps shifted; notes each image's publication."""

    def __init__(self, publishers: dict, window: list, published: dict):
        super().__init__(daemon=True)
        self.publishers, self.window, self.published = publishers, window, published
        self.span = window[-1][0] + 33_333_333  # ns: the next loop starts a frame after the window's last message
        self.done = threading.Event()

    def run(self) -> None:
        t0, wall0, loop = time.monotonic_ns(), time.time_ns(), 0
        while not self.done.is_set():
            shift = loop * self.span
            for offset, topic, data in self.window:
                wait = (t0 + shift + offset - time.monotonic_ns()) * 1e-9
                if wait > 0 and self.done.wait(wait):
                    return
                msg = restamped(data, wall0 + shift)  # wall-clock stamps: the chain runs as in the realtime graph
                self.publishers[topic].publish(msg)
                if topic == topics.ROOT.HAND_IMAGE:
                    self.published[cdr_header_stamp_ns(msg)] = time.time_ns()
            loop += 1


def one_round(bag: Path, window: list, seconds: float, domain: int, log_dir: Path, overrides: list[str]) -> dict:
    argv = [
        sys.executable,
        str(ROOT / "scripts" / "launch.py"),
        "--set",
        "mode=realtime",
        "--set",
        "record=false",
        "--set",
        f"domain_id={domain}",
        "--set",
        f"log_dir={log_dir}",
    ]
    for name in OTHERS_OFF:
        argv += ["--set", f"{name}.enabled=false"]
    for o in overrides:
        argv += ["--set", o]
    launcher = subprocess.Popen(
        argv, env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(launcher.stdout), daemon=True)
    reader.start()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Probe(context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    published: dict[int, int] = {}
    replay = None
    try:
        player = BagPlayer(node, bag, PlayOptions(topics=CHAIN_INPUTS))  # its publishers: the recorded QoS
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not (
            player.wait_for_subscribers(0.1, [topics.ROOT.HAND_IMAGE])
            and node.count_publishers(topics.ROOT.JOINT_VELOCITY_CMD) > 0
        ):
            ex.spin_once(timeout_sec=0.05)
        time.sleep(1.0)  # let every link match
        replay = Replay(player.publishers, window, published)
        replay.start()
        time.sleep(2.0)  # warm up: the first frames pay the imports and the allocations
        published.clear()
        with node.lock:
            for stage in node.stages.values():
                stage.clear()
        pid = chain_process_pid(lines)
        cpu0, t0 = (cpu_seconds(pid) if pid else None), time.monotonic()
        spin_end = time.monotonic() + seconds
        while time.monotonic() < spin_end:
            ex.spin_once(timeout_sec=0.05)
        cpu = (cpu_seconds(pid) - cpu0) / (time.monotonic() - t0) if pid and cpu0 is not None else float("nan")
        replay.done.set()
        replay.join(5.0)
        measured = dict(published)
        time.sleep(0.3)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
    finally:
        if replay is not None:
            replay.done.set()
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                stop_process(launcher)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    with node.lock:
        stages = {k: dict(v) for k, v in node.stages.items()}
    commands = stages["command"]
    lat = [(commands[s] - p) * 1e-6 for s, p in measured.items() if s in commands]
    chain = [
        ("published", measured),
        ("features", stages["features"]),
        ("twist", stages["twist"]),
        ("command", commands),
    ]
    parts = {
        f"{a}->{b}": [(db[s] - da[s]) * 1e-6 for s in da if s in db and s in commands]
        for (a, da), (b, db) in zip(chain, chain[1:], strict=False)
    }
    return {
        "latency_ms": lat,
        "images": len(measured),
        "unanswered": len(measured) - len(lat),
        "cpu": cpu,
        "stages": parts,
        "statuses": dict(node.statuses),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default="", help="a recorded run's bag (default: record one first)")
    ap.add_argument("--seconds", type=float, default=20.0, help="s measured per round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--window", type=float, default=8.0, help="s of the bag held in memory and looped")
    ap.add_argument("--domain", type=int, default=94)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="launcher override")
    ap.add_argument(
        "--hand-encodings",
        default="rgb8",
        help="comma-separated hand camera encodings (rgb8, bayer_rggb8): a bag recorded with each (unless --bag), "
        "their rounds alternated, each summarised and the ratio of medians to the first",
    )
    args = ap.parse_args(argv)
    encodings = [e.strip() for e in args.hand_encodings.split(",") if e.strip()]
    if args.bag and len(encodings) > 1:
        ap.error("--bag holds one encoding: give it alone, or record (no --bag) to compare --hand-encodings")
    work = Path(tempfile.mkdtemp(prefix="chain_latency_"))
    bags = {e: Path(args.bag) if args.bag else record_bag(work / f"recorded_{e}", args.domain, e) for e in encodings}
    windows = {e: load_window(b, args.window) for e, b in bags.items()}
    for e, b in bags.items():
        print(
            f"measure_chain_latency: hand camera {e}: bag {b} ({len(windows[e])} messages over {args.window:g} s, "
            f"looped), {args.rounds} rounds x {args.seconds:g} s",
            flush=True,
        )
    pooled = {e: [] for e in encodings}
    images, unanswered, cpus = dict.fromkeys(encodings, 0), dict.fromkeys(encodings, 0), {e: [] for e in encodings}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        for e in encodings:
            res = one_round(bags[e], windows[e], args.seconds, args.domain, work / f"round{r}_{e}", args.set)
            pooled[e] += res["latency_ms"]
            images[e] += res["images"]
            unanswered[e] += res["unanswered"]
            cpus[e].append(res["cpu"])
            loads.append(os.getloadavg()[0])
            lat = np.array(res["latency_ms"])
            stages = ", ".join(
                f"{k} {np.median(v):.2f}/{np.percentile(v, 99):.2f}" for k, v in res["stages"].items() if v
            )
            print(
                f"  round {r + 1} ({e}): {len(lat)} frames, median {np.median(lat):.2f} ms, p99 "
                f"{np.percentile(lat, 99):.2f} ms, {res['unanswered']} unanswered, chain CPU {res['cpu']:.2f} s/s; "
                f"stages (median/p99 ms): {stages}",
                flush=True,
            )
            print(
                "    driver statuses: "
                + "; ".join(f"{n} x {s} {r}" for (s, r), n in sorted(res["statuses"].items(), key=lambda kv: -kv[1])),
                flush=True,
            )
    medians = {}
    for e in encodings:
        lat = np.array(pooled[e])
        med, p99 = float(np.median(lat)), float(np.percentile(lat, 99))
        medians[e] = med
        print(
            f"chain alone, hand camera {e} (publication of the hand image -> joint command): median {med:.2f} ms, "
            f"p99 {p99:.2f} ms, max {lat.max():.2f} ms over {len(lat)} frames ({unanswered[e]} of {images[e]} "
            f"unanswered); chain CPU {np.nanmean(cpus[e]):.2f} s/s; load average {min(loads):.1f}-{max(loads):.1f} "
            "(2 cores)"
        )
        print(
            f"  targets: median <= {TARGETS['median_ms']} ms {'met' if med <= TARGETS['median_ms'] else 'NOT met'}, "
            f"p99 <= {TARGETS['p99_ms']} ms {'met' if p99 <= TARGETS['p99_ms'] else 'NOT met'}"
        )
    for e in encodings[1:]:
        print(f"ratio of medians {e} / {encodings[0]}: {medians[e] / medians[encodings[0]]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
