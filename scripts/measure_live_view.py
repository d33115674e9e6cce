"""The live view's cost during a spray run: the graph with `--set live_view=true` and one viewer (this script, a
Foxglove WebSocket client subscribed to the channels of the shipped layout, or to all with --all), the live view
process's CPU time (user + system, /proc/<pid>/stat) over the run, what the viewer received, and the run's
results beside those of the same run without the live view.

    scripts/run.sh python scripts/measure_live_view.py --leaves 4            # both runs, a table at the end
    scripts/run.sh python scripts/measure_live_view.py --leaves 4 --no-baseline
    scripts/run.sh python scripts/measure_live_view.py --leaves 10 --robot robot_two_arms.yaml --speed 0.45  # two arms
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import websockets

from spray_core.robot import RobotGeometry
from spray_live_view import layout

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def find_live_view() -> int | None:
    """The pid of the live view process started by this script's run (its console script in its command line)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(part.endswith(b"spray_live_view/live_view") for part in cmd):
            return int(entry.name)
    return None


def cpu_seconds(pid: int) -> float | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime


class Sampler(threading.Thread):
    """Samples the live view's CPU time every 0.2 s until it is gone; keeps the last value and the wall span."""

    def __init__(self):
        super().__init__(daemon=True)
        self.pid = None
        self.cpu = None
        self.first = self.last = None
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            if self.pid is None:
                self.pid = find_live_view()
                if self.pid is not None:
                    self.first = time.monotonic()
            else:
                c = cpu_seconds(self.pid)
                if c is None:
                    return
                self.cpu, self.last = c, time.monotonic()
            time.sleep(0.2)


async def viewer(port: int, topics: set[str] | None, stats: dict, stop: threading.Event):
    while not stop.is_set():
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
            print("viewer: connected", file=sys.stderr)
            break
        except (OSError, websockets.InvalidHandshake, websockets.InvalidURI) as exc:  # not up yet
            if os.environ.get("LV_DEBUG"):
                print(f"viewer: {exc!r}", file=sys.stderr)
            await asyncio.sleep(0.2)
    else:
        return
    subs, next_id = {}, 1
    try:
        while not stop.is_set():
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                if frame[0] == 0x01:
                    topic = subs[int.from_bytes(frame[1:5], "little")]
                    n, size = stats.get(topic, (0, 0))
                    stats[topic] = (n + 1, size + len(frame) - 13)
                continue
            msg = json.loads(frame)
            if msg["op"] == "advertise":
                new = []
                for ch in msg["channels"]:
                    if topics is None or ch["topic"] in topics:
                        subs[next_id] = ch["topic"]
                        new.append({"id": next_id, "channelId": ch["id"]})
                        next_id += 1
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                print(f"viewer: subscribed to {len(new)} of {len(msg['channels'])} channels", file=sys.stderr)
    except websockets.ConnectionClosed:
        pass
    finally:
        await ws.close()


def run_once(args, live: bool) -> dict:
    cmd = [sys.executable, "-m", "spray_eval.spray_run", "--leaves", str(args.leaves), "--no-record", "--no-plots"]
    cmd += ["--seed", str(args.seed), "--domain", str(args.domain)]
    if args.robot:
        cmd += ["--set", f"robot_geometry={args.robot}"]
    if args.speed:
        cmd += ["--speed", str(args.speed)]
    if live:
        cmd += ["--set", "live_view=true"]
    sampler, stats, stop = Sampler(), {}, threading.Event()
    client = None
    if live:
        sampler.start()
        topics = None if args.all else layout_topics(args.robot)

        def watch():
            try:
                asyncio.run(viewer(8765, topics, stats, stop))
            except Exception as exc:  # noqa: BLE001 - said in the output, the run goes on
                stats["viewer error"] = (0, 0)
                print(f"viewer failed: {exc!r}", file=sys.stderr)

        client = threading.Thread(target=watch, daemon=True)
        client.start()
    t0 = time.monotonic()
    out = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - t0
    stop.set()
    sampler.stop.set()
    if client is not None:
        client.join(timeout=5.0)
    run_dir = next((line.split()[-1] for line in out.stdout.splitlines() if "run directory" in line.lower()), None)
    results = {}
    if run_dir and (Path(run_dir) / "results.json").is_file():
        results = json.loads((Path(run_dir) / "results.json").read_text())["summary"]
    return {
        "code": out.returncode,
        "wall_s": wall,
        "results": results,
        "summary_lines": [line for line in out.stdout.splitlines() if "effective" in line][-2:],
        "cpu_s": sampler.cpu,
        "live_s": (sampler.last - sampler.first) if sampler.first and sampler.last else None,
        "received": stats,
        "run_dir": run_dir,
    }


def layout_topics(robot: str) -> set[str]:
    """What the shipped layout of the robot's arms reads, and /tf."""
    return layout.read_topics(layout.layout(RobotGeometry.load(robot or None).arm_names)) | {"/tf", "/tf_static"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leaves", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain", type=int, default=88)
    ap.add_argument("--all", action="store_true", help="the viewer subscribes to every channel")
    ap.add_argument("--no-baseline", action="store_true", help="skip the run without the live view")
    ap.add_argument("--speed", type=float, default=0.0, help="constant platform speed, m/s (0: the scenario's ramp)")
    ap.add_argument("--robot", default="", help="robot file (robot_two_arms.yaml: both arms, their layout)")
    args = ap.parse_args(argv)
    runs = {"live view + 1 viewer": run_once(args, True)}
    if not args.no_baseline:
        runs["without live view"] = run_once(args, False)
    for name, r in runs.items():
        print(f"== {name}: exit {r['code']}, {r['wall_s']:.1f} s wall, run dir {r['run_dir']}")
        print("   results:", json.dumps(r["results"], sort_keys=True))
        if r["cpu_s"] is not None:
            print(
                f"   live view CPU {r['cpu_s']:.2f} s over {r['live_s']:.1f} s alive "
                f"= {100 * r['cpu_s'] / r['live_s']:.1f} % of one core"
            )
        for topic, (n, size) in sorted(r["received"].items()):
            print(f"   received {topic}: {n} messages, {size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
