#!/usr/bin/env python3
"""Image transport benchmark: one-way latency and loss of sensor_msgs/Image between two processes.

For each Fast DDS configuration (the shipped profile src/spray_core/config/fastdds_profile.xml, and Fast DDS'
defaults with FASTRTPS_DEFAULT_PROFILES_FILE unset) and each stream (hand camera 640x480 rgb8 at 30 Hz, scene
camera 1296x966 rgb8 at 10 Hz) it starts a subscriber process and a publisher process in an isolated domain,
publishes for a few seconds with the stack's SENSOR_QOS, and prints the latency (receive time minus the stamp
set just before publish; one machine, one clock) median and p99, the loss, and the ratio shipped/default.
It also prints the cost of array_to_image + image_to_array per frame.

    scripts/run.sh python scripts/bench_image_transport.py [--duration 4] [--domain 13]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "src" / "spray_core" / "config" / "fastdds_profile.xml"
TOPIC = "/bench/image_raw"
STREAMS = (("hand 640x480 rgb8 @30 Hz", 640, 480, 30.0), ("scene 1296x966 rgb8 @10 Hz", 1296, 966, 10.0))


# Child processes ------------------------------------------------------------------------------------------


def run_publisher(width: int, height: int, rate: float, count: int) -> None:
    import rclpy
    from sensor_msgs.msg import Image

    from spray_core.ros.conversions import array_to_image, ns_to_stamp
    from spray_core.ros.qos import SENSOR_QOS

    rclpy.init()
    node = rclpy.create_node("bench_image_publisher")
    pub = node.create_publisher(Image, TOPIC, SENSOR_QOS)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(4)]
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)  # let the reliable endpoints finish matching both ways
    period = 1.0 / rate
    t_next = time.monotonic()
    for i in range(count):
        msg = array_to_image(frames[i % len(frames)], "rgb8", frame_id=f"bench:{i}")
        sleep = t_next - time.monotonic()
        if sleep > 0:
            time.sleep(sleep)
        msg.header.stamp = ns_to_stamp(time.time_ns())
        pub.publish(msg)
        t_next += period
    time.sleep(1.0)  # keep the writer alive for repairs of the last samples
    node.destroy_node()
    rclpy.shutdown()


def run_subscriber(width: int, height: int, count: int, timeout: float) -> None:
    import rclpy
    from sensor_msgs.msg import Image

    from spray_core.ros.conversions import image_to_array, stamp_to_ns
    from spray_core.ros.qos import SENSOR_QOS

    rclpy.init()
    node = rclpy.create_node("bench_image_subscriber")
    latencies: list[int] = []
    seen: set[int] = set()
    bad = 0

    def on_image(msg: Image) -> None:
        nonlocal bad
        now = time.time_ns()
        latencies.append(now - stamp_to_ns(msg.header.stamp))
        seen.add(int(msg.header.frame_id.split(":")[1]))
        if image_to_array(msg).shape != (height, width, 3):
            bad += 1

    node.create_subscription(Image, TOPIC, on_image, SENSOR_QOS)
    print("READY", flush=True)
    end = time.monotonic() + timeout
    received, last_change = 0, time.monotonic()
    while time.monotonic() < end and len(seen) < count:
        rclpy.spin_once(node, timeout_sec=0.1)
        if len(latencies) != received:
            received, last_change = len(latencies), time.monotonic()
        elif received and time.monotonic() - last_change > 3.0:  # the stream ended with losses
            break
    print(json.dumps({"latencies_ns": latencies, "unique": len(seen), "bad": bad}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


# Parent ------------------------------------------------------------------------------------------------


def bench_env(domain: int, profile: Path | None) -> dict:
    from spray_core.ros.process import child_env

    profile_vars = {
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile) if profile else None,
        "FASTDDS_DEFAULT_PROFILES_FILE": None,
    }
    return child_env(domain, **profile_vars)


def measure(width: int, height: int, rate: float, duration: float, domain: int, profile: Path | None) -> dict:
    count = max(1, int(round(duration * rate)))
    from spray_core.ros.process import stop_process

    env = bench_env(domain, profile)
    me = [sys.executable, str(Path(__file__).resolve())]
    geometry = ["--width", str(width), "--height", str(height), "--rate", str(rate), "--count", str(count)]
    sub = subprocess.Popen(
        me + ["--role", "sub", *geometry, "--timeout", str(duration + 30)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    pub = None
    try:
        line = sub.stdout.readline()
        if line.strip() != "READY":
            raise RuntimeError(f"subscriber did not start: {line!r} {sub.stderr.read()}")
        pub = subprocess.Popen(
            me + ["--role", "pub", *geometry], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        out, err = sub.communicate(timeout=duration + 40)
        pub_out, pub_err = pub.communicate(timeout=20)
    finally:
        stop_process(sub)
        if pub is not None:
            stop_process(pub)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"subscriber gave no result; stderr: {err[-2000:]}")
    res = json.loads(lines[-1])
    lat_ms = np.asarray(res["latencies_ns"], dtype=float) / 1e6
    xml_errors = [ln for ln in (out + err + pub_out + pub_err).splitlines() if "XMLPARSER" in ln]
    return {
        "sent": count,
        "received": int(lat_ms.size),
        "lost": count - res["unique"],
        "bad": res["bad"],
        "median_ms": float(np.median(lat_ms)) if lat_ms.size else float("nan"),
        "p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms.size else float("nan"),
        "max_ms": float(lat_ms.max()) if lat_ms.size else float("nan"),
        "xml_errors": xml_errors,
    }


def conversion_cost(width: int, height: int, repeats: int = 60) -> dict:
    from spray_core.ros.conversions import array_to_image, image_to_array

    a = np.random.default_rng(1).integers(0, 256, (height, width, 3), dtype=np.uint8)
    rgb, bgr = array_to_image(a, "rgb8"), array_to_image(a, "bgr8")
    out = {}
    for name, fn in (
        ("array_to_image", lambda: array_to_image(a, "rgb8")),
        ("image_to_array (view)", lambda: image_to_array(rgb)),
        ("image_to_array bgr8 (copy)", lambda: image_to_array(bgr)),
    ):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = float(np.median(times) * 1e3)
    round_trip = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        b = image_to_array(array_to_image(a, "rgb8"))
        round_trip.append(time.perf_counter() - t0)
    assert np.array_equal(a, b)
    out["array_to_image + image_to_array"] = float(np.median(round_trip) * 1e3)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=4.0, help="seconds of publishing per stream")
    parser.add_argument("--domain", type=int, default=13, help="ROS_DOMAIN_ID of the benchmark processes")
    parser.add_argument("--profile", type=Path, default=PROFILE, help="Fast DDS profile to compare")
    parser.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    parser.add_argument("--width", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--height", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--timeout", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "pub":
        run_publisher(args.width, args.height, args.rate, args.count)
        return 0
    if args.role == "sub":
        run_subscriber(args.width, args.height, args.count, args.timeout)
        return 0

    print(
        f"image transport benchmark: {args.duration:g} s per stream, ROS_DOMAIN_ID={args.domain}, "
        f"SENSOR_QOS (reliable, keep last 5), {os.cpu_count()} CPUs"
    )
    configs = (("shipped profile", args.profile), ("Fast DDS defaults", None))
    results = {}
    for label, width, height, rate in STREAMS:
        for cfg_name, profile in configs:
            r = measure(width, height, rate, args.duration, args.domain, profile)
            results[(label, cfg_name)] = r
            warn = f"  XML errors: {r['xml_errors']}" if r["xml_errors"] else ""
            print(
                f"  {label:28s} {cfg_name:18s} median {r['median_ms']:7.2f} ms  p99 {r['p99_ms']:7.2f} ms  "
                f"max {r['max_ms']:7.2f} ms  received {r['received']}/{r['sent']}  lost {r['lost']}"
                f"  bad {r['bad']}{warn}"
            )
        a, b = results[(label, "shipped profile")], results[(label, "Fast DDS defaults")]
        print(
            f"  {label:28s} ratio shipped/default: median {a['median_ms'] / b['median_ms']:.2f}, "
            f"p99 {a['p99_ms'] / b['p99_ms']:.2f}"
        )
    print("conversion cost per frame (median, this process):")
    for label, width, height, _ in STREAMS:
        costs = conversion_cost(width, height)
        print(f"  {label:28s} " + ", ".join(f"{k} {v:.3f} ms" for k, v in costs.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
