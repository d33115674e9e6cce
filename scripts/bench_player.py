#!/usr/bin/env python3
"""How late the player publishes: a bag played by `spray_bag.player.BagPlayer` (its own process per variant), every
publish call timed, the lateness of each message printed as median, p99, max and the count over 5 ms (and 50 ms).

    scripts/run.sh python scripts/bench_player.py BAG [--topics /a /b] [--rate 1] [--sink]
        [--baseline REF] [--realtime-priority P] [--domain 91]

The lateness is measured from outside the player, the same way for every variant: the k-th publish of a topic is
the k-th message of that topic in log-time order (read with the `mcap` library, not ours); with the schedule's
origin t0 taken as the one that makes the least late message exactly on time (the player never publishes early),
lateness = publish instant - (t0 + (log time - first log time) / rate). `--baseline REF` plays the same bag with
the spray_bag package of that git revision too (extracted with `git archive`, first on PYTHONPATH), so the old and
the new player are compared in one run; `--sink` adds a subscriber process for every played topic (taking the
raw bytes), so the publishes deliver the data. Default topics: the hand camera's image and info and /joint_states.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TOPICS = ["/hand_camera/image_raw", "/hand_camera/camera_info", "/joint_states"]


def expected_times(bag: Path, topics: list[str], start_offset_s: float) -> tuple[dict[str, list[int]], int]:
    """{topic: its log times, sorted}, first log time of the bag (the `mcap` library's reader, not spray_bag's)."""
    from mcap.reader import make_reader

    files = [bag] if bag.is_file() else sorted(bag.glob("*.mcap"))
    times: dict[str, list[int]] = {t: [] for t in topics}
    start = None
    for path in files:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary.statistics is not None and summary.statistics.message_count:
                first = summary.statistics.message_start_time
            else:
                first = min(ci.message_start_time for ci in summary.chunk_indexes)
            start = first if start is None else min(start, first)
            for _, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
                times[channel.topic].append(message.log_time)
    first_ns = start + int(start_offset_s * 1e9)
    return {t: sorted(x for x in v if x >= first_ns) for t, v in times.items()}, first_ns


def lateness_figures(published: dict[str, list[float]], expected: dict[str, list[int]], first_ns: int, rate: float):
    import numpy as np

    due, pub = [], []
    for topic, stamps in published.items():
        logs = expected[topic][: len(stamps)]
        due.extend((t - first_ns) / 1e9 / rate for t in logs)
        pub.extend(stamps[: len(logs)])
    due, pub = np.asarray(due), np.asarray(pub)
    late = pub - due
    late = (late - late.min()) * 1e3
    per_topic, k = {}, 0
    for topic, stamps in published.items():
        n = min(len(stamps), len(expected[topic]))
        per_topic[topic] = round(float(np.percentile(late[k : k + n], 99)), 3) if n else 0.0
        k += n
    return {
        "p99_ms_by_topic": per_topic,
        "messages": int(len(late)),
        "missing": int(sum(len(v) for v in expected.values()) - len(late)),
        "median_ms": round(float(np.median(late)), 3),
        "p99_ms": round(float(np.percentile(late, 99)), 3),
        "max_ms": round(float(late.max()), 3),
        "over_5ms": int((late > 5).sum()),
        "over_50ms": int((late > 50).sum()),
    }


def worker(args) -> None:
    """One variant: play the bag with whatever spray_bag is first on sys.path; print publish instants as JSON."""
    import rclpy

    import spray_bag.player as player_module
    from spray_bag.player import BagPlayer, PlayOptions

    rclpy.init()
    node = rclpy.create_node("bench_player")
    opts = PlayOptions(topics=args.topics, rate=args.rate, start_offset_s=args.start_offset)
    if args.realtime_priority[0] and hasattr(opts, "realtime_priority"):
        opts.realtime_priority = args.realtime_priority[0]
    player = BagPlayer(node, args.bag, opts)
    stamps: dict[str, list[float]] = {t: [] for t in player.publishers}
    durations: list[float] = []  # of each publish call
    for topic, pub in player.publishers.items():
        real = pub.publish

        def timed(data, real=real, out=stamps[topic], spent=durations):
            t = time.monotonic()
            out.append(t)
            real(data)
            spent.append(time.monotonic() - t)

        pub.publish = timed
    if args.sink:
        player.wait_for_subscribers(30.0)
    waits = []
    real_read_ahead = player_module.playback.ReadAhead if hasattr(player_module, "playback") else None
    if real_read_ahead is not None:

        class Counted(real_read_ahead):
            def close(self):
                waits.append(getattr(self, "waits", 0))
                super().close()

        player_module.playback.ReadAhead = Counted
    t0 = time.monotonic()
    player.play()
    wall = time.monotonic() - t0
    own = player.lateness.summary() if hasattr(player, "lateness") else None
    player.close()
    node.destroy_node()
    rclpy.try_shutdown()
    peak_mb = next(int(x.split()[1]) / 1024 for x in open("/proc/self/status") if x.startswith("VmHWM:"))
    spent = sorted(durations)
    publish_ms = {"median": spent[len(spent) // 2] * 1e3, "p99": spent[int(len(spent) * 0.99)] * 1e3} if spent else {}
    print(
        json.dumps(
            {
                "stamps": stamps,
                "wall_s": wall,
                "own": own,
                "module": player_module.__file__,
                "publish_ms": publish_ms,
                "reader_behind": sum(waits),
                "peak_rss_mb": peak_mb,
            }
        )
    )


def sink(topics: list[str]) -> None:
    """A subscriber for every topic (raw bytes, the recorded type), spun until SIGTERM."""
    import signal

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from spray_bag.reader import Bag
    from spray_bag.ros_qos import import_message_class

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    bag_path, topics = topics[0], topics[1:]
    with Bag(bag_path) as bag:
        types = {t: bag.topics[t].type for t in topics}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_player_sink")
    for topic, type_name in types.items():
        node.create_subscription(import_message_class(type_name), topic, lambda _m: None, 100, raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


def run_variant(name: str, args, pythonpath: str | None, priority: int) -> dict:
    from spray_core.ros.process import child_env, stop_process

    env = child_env(args.domain)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    argv = [sys.executable, __file__, str(args.bag), "--worker", "--rate", str(args.rate)]
    argv += ["--start-offset", str(args.start_offset), "--topics", *args.topics]
    if args.sink:
        argv.append("--sink")
    if priority:
        argv += ["--realtime-priority", str(priority)]
    sink_proc = None
    if args.sink:
        sink_argv = [sys.executable, __file__, str(args.bag), "--sink-worker", "--topics", *args.topics]
        sink_proc = subprocess.Popen(sink_argv, env=child_env(args.domain))
    try:
        out = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    finally:
        if sink_proc is not None:
            stop_process(sink_proc)
    if out.returncode != 0:
        raise SystemExit(f"{name}: player failed ({out.returncode}):\n{out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"{name}: {result['module']}, {result['wall_s']:.1f} s", file=sys.stderr)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--topics", nargs="+", default=DEFAULT_TOPICS)
    parser.add_argument("--rate", type=float, default=1.0)
    parser.add_argument("--start-offset", type=float, default=0.0)
    parser.add_argument("--sink", action="store_true", help="a subscriber process for the played topics")
    parser.add_argument("--baseline", default="", metavar="REF", help="also play with spray_bag of this git revision")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        nargs="+",
        default=[0],
        help="the player's SCHED_FIFO priority (0: none; the current code; several values: a run each)",
    )
    parser.add_argument("--domain", type=int, default=91)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--sink-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args)
    if args.sink_worker:
        return sink([str(args.bag), *args.topics])
    expected, first_ns = expected_times(args.bag, args.topics, args.start_offset)
    variants = [(f"current, SCHED_FIFO {p}" if p else "current", None, p) for p in args.realtime_priority]
    with tempfile.TemporaryDirectory(prefix="bench_player_") as tmp:
        if args.baseline:
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.baseline, "src/spray_bag/spray_bag"],
                capture_output=True,
                check=True,
            )
            subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
            variants.insert(0, (f"baseline {args.baseline}", str(Path(tmp) / "src" / "spray_bag"), 0))
        rows = {}
        for name, path, priority in variants:
            result = run_variant(name, args, path, priority)
            rows[name] = lateness_figures(result["stamps"], expected, first_ns, args.rate)
            rows[name]["reader_behind"] = result["reader_behind"]
            rows[name]["peak_rss_mb"] = round(result["peak_rss_mb"])
            rows[name]["publish_call_ms"] = {k: round(v, 3) for k, v in result["publish_ms"].items()}
            if result["own"] is not None:
                rows[name]["player_own_p99_ms"] = round(result["own"]["p99_ms"], 3)
    print(
        f"bag {args.bag}, topics {' '.join(args.topics)}, rate {args.rate:g}, sink {args.sink}, load {os.getloadavg()}"
    )
    for name, row in rows.items():
        print(f"{name:>24}: " + ", ".join(f"{k} {v}" for k, v in row.items()))
    if args.baseline:
        old = rows[variants[0][0]]
        for name, *_ in variants[1:]:
            for key in ("p99_ms", "max_ms"):
                if rows[name][key] > 0:
                    print(f"{key} ratio baseline / {name}: {old[key] / rows[name][key]:.1f}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
