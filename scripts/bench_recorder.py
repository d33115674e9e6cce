#!/usr/bin/env python3
"""Recorder throughput at the full sensor rate: a publisher process sends the stack's stream for N seconds (hand
camera 640x480 rgb8 at 30 Hz, scene camera 1296x966 rgb8 at 10 Hz, joint states at 200 Hz, twist commands and
camera infos), the recorder (`python -m spray_bag.cli record`, its own process) records it; printed per compression
(zstd and none in the same run): data and file throughput (MB/s), messages lost (published - written, should be 0),
the recorder's CPU use (user+sys seconds per wall second from /proc/<pid>/stat) and its resident memory.

    scripts/run.sh python scripts/bench_recorder.py [--seconds 10] [--domain 58] [--compressions zstd none]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TOPICS = {  # topic: (kind, rate Hz)
    "/hand_camera/image_raw": ("hand", 30.0),
    "/scene_camera/image_raw": ("scene", 10.0),
    "/joint_states": ("joints", 200.0),
    "/hand_camera/camera_info": ("info", 30.0),
    "/servo/twist_cmd": ("twist", 30.0),
}


def _proc_cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return 0.0


def publisher(seconds: float) -> None:
    """Child process: wait for the recorder to subscribe, publish at the nominal rates, print counts as JSON."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import CameraInfo, Image, JointState

    from spray_core.ros import qos
    from spray_core.ros.conversions import ns_to_stamp

    rclpy.init()
    node = rclpy.create_node("bench_recorder_publisher")
    rng = np.random.default_rng(0)

    def frames(w, h):  # textured scene with sensor noise: compresses like a rendered image, not like zeros
        y, x = np.mgrid[0:h, 0:w]
        base = np.stack([(x * 255 // w), (y * 255 // h), ((x + y) % 64) * 4], axis=-1).astype(np.int16)
        return [np.clip(base + rng.integers(-6, 7, base.shape), 0, 255).astype(np.uint8).tobytes() for _ in range(4)]

    hand, scene = frames(640, 480), frames(1296, 966)
    kinds = {
        "hand": (Image, qos.SENSOR_QOS),
        "scene": (Image, qos.SENSOR_QOS),
        "joints": (JointState, qos.SENSOR_QOS),
        "info": (CameraInfo, qos.SENSOR_QOS),
        "twist": (TwistStamped, qos.COMMAND_QOS),
    }
    pubs = {t: node.create_publisher(kinds[k][0], t, kinds[k][1]) for t, (k, _) in TOPICS.items()}
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < deadline:
        time.sleep(0.05)

    def make(kind, i, stamp):
        if kind in ("hand", "scene"):
            w, h, data = (640, 480, hand) if kind == "hand" else (1296, 966, scene)
            m = Image(height=h, width=w, encoding="rgb8", step=3 * w)
            m.data = data[i % 4]
        elif kind == "joints":
            m = JointState(name=["waist", "shoulder", "elbow", "wrist"], position=[0.001 * i] * 4, velocity=[0.1] * 4)
        elif kind == "info":
            m = CameraInfo(width=640, height=480, distortion_model="plumb_bob", d=[0.0] * 5)
        else:
            m = TwistStamped()
            m.twist.linear.x = 0.001 * i
        m.header.stamp = stamp
        return m

    counts = {t: 0 for t in TOPICS}
    t0 = time.monotonic()
    print("START", flush=True)
    next_due = {t: t0 for t in TOPICS}
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        for topic, (kind, rate) in TOPICS.items():
            if now >= next_due[topic]:
                pubs[topic].publish(make(kind, counts[topic], ns_to_stamp(time.time_ns())))
                counts[topic] += 1
                next_due[topic] += 1.0 / rate
        time.sleep(max(0.0, min(next_due.values()) - time.monotonic()))
    elapsed = time.monotonic() - t0
    time.sleep(1.0)
    print(json.dumps({"counts": counts, "elapsed": elapsed}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def run_once(compression: str, seconds: float, domain: int, workdir: Path, stop_signal=signal.SIGINT) -> dict:
    from spray_core.ros.process import child_env, stop_process

    out = workdir / f"bench_{compression}"
    env = child_env(domain)
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "spray_bag.cli",
            "record",
            "-o",
            str(out),
            "--compression",
            compression,
            "--topics",
            *TOPICS,
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    pub = subprocess.Popen(
        [sys.executable, __file__, "--publisher", "--seconds", str(seconds)], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        line = pub.stdout.readline()
        if line.strip() != "START":
            raise RuntimeError(f"publisher did not start: {line!r}")
        cpu0, w0 = _proc_cpu_seconds(rec.pid), time.monotonic()
        result = json.loads(pub.stdout.readline())
        pub.wait(timeout=30)
        cpu1, w1 = _proc_cpu_seconds(rec.pid), time.monotonic()
        rss = _proc_rss_mb(rec.pid)
        rec.send_signal(stop_signal)
        stdout, stderr = rec.communicate(timeout=120)
    finally:
        stop_process(pub)
        stop_process(rec)
    if rec.returncode != 0:
        raise RuntimeError(f"recorder failed: {stderr[-1500:]}")
    stats = json.loads(stdout.strip().splitlines()[-1])
    written = stats["written"]
    published = result["counts"]
    from spray_bag.reader import Bag

    with Bag(out) as bag:
        in_file = {t: bag.topics[t].message_count if t in bag.topics else 0 for t in TOPICS}
        data_bytes = sum(len(m.data) for m in bag.messages())
    file_bytes = sum(p.stat().st_size for p in out.glob("*.mcap"))
    shutil.rmtree(out, ignore_errors=True)
    return {
        "compression": compression,
        "seconds": result["elapsed"],
        "published": sum(published.values()),
        "written": sum(written.values()),
        "in_file": sum(in_file.values()),
        "lost": {t: published[t] - in_file[t] for t in TOPICS if published[t] != in_file[t]},
        "data_MBps": data_bytes / 1e6 / result["elapsed"],
        "file_MBps": file_bytes / 1e6 / result["elapsed"],
        "ratio": file_bytes / max(1, data_bytes),
        "cpu_per_wall_s": (cpu1 - cpu0) / (w1 - w0),
        "rss_MB": rss,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--domain", type=int, default=58)
    ap.add_argument("--compressions", nargs="+", default=["zstd", "none"])
    ap.add_argument("--stop-signal", choices=("INT", "TERM"), default="INT", help="how the recorder is stopped")
    ap.add_argument("--json", action="store_true", help="one JSON line per compression instead of the table")
    ap.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publisher:
        publisher(args.seconds)
        return
    workdir = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    try:
        if not args.json:
            print(
                f"{'compression':>11} {'s':>5} {'published':>9} {'in file':>8} {'lost':>5} {'data MB/s':>9} "
                f"{'file MB/s':>9} {'ratio':>5} {'CPU s/s':>7} {'RSS MB':>6}"
            )
        for comp in args.compressions:
            r = run_once(comp, args.seconds, args.domain, workdir, getattr(signal, "SIG" + args.stop_signal))
            if args.json:
                print(json.dumps(r), flush=True)
                continue
            lost = sum(r["lost"].values())
            print(
                f"{comp:>11} {r['seconds']:5.1f} {r['published']:9d} {r['in_file']:8d} {lost:5d} "
                f"{r['data_MBps']:9.1f} {r['file_MBps']:9.1f} {r['ratio']:5.2f} {r['cpu_per_wall_s']:7.2f} "
                f"{r['rss_MB']:6.0f}",
                flush=True,
            )
            if r["lost"]:
                print(f"             lost per topic: {r['lost']}", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
