#!/usr/bin/env python3
"""CPU per callback of rclpy's executors with a container's entities, in one run:

    scripts/run.sh python scripts/bench_executor.py [--seconds 3] [--domain 89]

Three nodes with the control container's entity counts (5 publishers and 4 subscriptions each, the parameter
services and QoS event handlers rclpy adds by default) and one timer due every 0.5 ms, spun by rclpy's
SingleThreadedExecutor and by its EventsExecutor (rclpy.experimental), alternated twice. The timer asks for more
callbacks than either executor can serve, so each spins flat out: CPU per callback = process CPU time / timer
callbacks, and it is the executor's own overhead (the callback does nothing). The single-threaded executor
rebuilds its wait set from every entity of every node for each callback; the events executor does not.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Bool

KINDS = ("single_threaded", "events")


def per_callback_us(kind: str, seconds: float, domain: int) -> tuple[float, int]:
    """(CPU µs per timer callback, callbacks) of `seconds` of spinning with the given executor."""
    from rclpy.experimental import EventsExecutor

    context = Context()
    rclpy.init(context=context, domain_id=domain)
    nodes, count = [], [0]
    try:
        for k in range(3):
            n = Node(f"bench_executor_{k}", context=context)
            for i in range(5):
                n.create_publisher(Bool, f"/bench_executor/p{k}_{i}", 10)
            for i in range(4):
                n.create_subscription(Bool, f"/bench_executor/s{k}_{i}", lambda _m: None, 10)
            nodes.append(n)

        def tick():
            count[0] += 1

        nodes[0].create_timer(0.0005, tick)
        executor = EventsExecutor(context=context) if kind == "events" else SingleThreadedExecutor(context=context)
        for n in nodes:
            executor.add_node(n)
        for _ in range(100):  # warm-up
            executor.spin_once(timeout_sec=0.1)
        count[0] = 0
        cpu0, end = time.process_time(), time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        cpu = time.process_time() - cpu0
        executor.shutdown()
        return cpu / max(count[0], 1) * 1e6, count[0]
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown(context=context)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="per executor and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--domain", type=int, default=89)
    args = ap.parse_args(argv)
    results: dict = {k: [] for k in KINDS}
    for r in range(args.rounds):
        for kind in KINDS:
            us, n = per_callback_us(kind, args.seconds, args.domain)
            results[kind].append(us)
            print(
                f"round {r + 1}: {kind:16s} {us:7.0f} us CPU per callback ({n} callbacks in {args.seconds:g} s)",
                flush=True,
            )
    med = {k: statistics.median(v) for k, v in results.items()}
    print(
        f"median: single_threaded {med['single_threaded']:.0f} us, events {med['events']:.0f} us per callback; "
        f"ratio events / single_threaded {med['events'] / med['single_threaded']:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
