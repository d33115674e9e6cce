#!/usr/bin/env python3
"""Real-time factor of the simulator (sim seconds per wall second) and the render cost of each camera.

Runs the simulator node as its own process (default scenario, both cameras, every disturbance on):
1. lockstep, acknowledged by an in-process node of this script that subscribes both cameras and answers each
   hand frame with a zero joint command stamped like the image (what the driver does);
2. free-running lockstep (`lockstep_ack_topics: [""]`, nobody waits);
and reads the RTF, the median render cost per camera and the lockstep timeouts from the simulator's final
/diagnostics status. Also times the core alone (no ROS): render of each camera.

    scripts/run.sh python scripts/bench_sim_rtf.py [--sim-time 10] [--domain 25]

Target (DESIGN/brief): RTF >= 4 in lockstep with both cameras on this 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import qos, topics
from spray_core.ros.process import child_env, stop_process

ROOT = Path(__file__).resolve().parents[1]
SIM_YAML = ROOT / "src" / "spray_sim" / "config" / "sim.yaml"


class Acknowledger(Node):
    def __init__(self, context, ack: bool):
        super().__init__("bench_sim_acknowledger", context=context)
        self.ack = ack
        self.counts = {"hand": 0, "scene": 0}
        self.final: dict | None = None
        self.pub = self.create_publisher(JointState, topics.JOINT_VELOCITY_CMD, qos.COMMAND_QOS)
        self.create_subscription(Image, topics.HAND_IMAGE, self._on_hand, qos.SENSOR_QOS)
        self.create_subscription(Image, topics.SCENE_IMAGE, self._on_scene, qos.SENSOR_QOS)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, qos.EVENT_QOS)

    def _on_hand(self, msg: Image) -> None:
        self.counts["hand"] += 1
        if self.ack:
            cmd = JointState(name=list(ACTIVE_JOINTS), velocity=[0.0] * 4)
            cmd.header.stamp = msg.header.stamp
            self.pub.publish(cmd)

    def _on_scene(self, msg: Image) -> None:
        self.counts["scene"] += 1

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.endswith(": simulator") and st.message.startswith("finished"):
                self.final = {kv.key: kv.value for kv in st.values}


def run(
    domain: int, sim_time: float, lockstep_acks: bool, seed: int, threads: int, extra: list[str]
) -> tuple[dict, dict, float]:
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Acknowledger(context, ack=lockstep_acks)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    cmd = [
        sys.executable,
        "-m",
        "spray_sim.sim_node",
        "--ros-args",
        "--params-file",
        str(SIM_YAML),
        "-p",
        "mode:=lockstep",
        "-p",
        f"max_sim_time:={sim_time}",
        "-p",
        f"seed:={seed}",
        "-p",
        "num_leaves:=100",
        "-p",
        f"opencv_threads:={threads}",
    ]
    for p in extra:
        cmd += ["-p", p]
    if not lockstep_acks:
        cmd += ["-p", 'lockstep_ack_topics:=[""]']
    proc = subprocess.Popen(
        cmd, env=child_env(domain_id=domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    t0 = time.monotonic()
    try:
        deadline = t0 + 60.0 + 5.0 * sim_time
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        stop_process(proc)
        output = proc.stdout.read()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    if node.final is None:
        raise SystemExit(f"no final status from the simulator:\n{output}")
    return node.final, node.counts, time.monotonic() - t0


def core_render_cost(seed: int, frames: int = 40) -> dict:
    from spray_sim.scenario import load_scenario
    from spray_sim.simulation import Simulation

    sim = Simulation(load_scenario(None, seed=seed))
    # drive to cruise speed so the motion blur is on, as in a run
    while sim.t < 2.0:
        sim.advance()
    out = {}
    for which in ("hand", "scene"):
        ms = []
        for _ in range(frames):
            t = time.perf_counter()
            sim.render(which)
            ms.append((time.perf_counter() - t) * 1e3)
        out[which] = float(np.median(ms))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-time", type=float, default=10.0, help="sim seconds per run")
    ap.add_argument("--domain", type=int, default=25, help="ROS_DOMAIN_ID (the sim team's range is 20-29)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--opencv-threads", type=int, default=2, help="the simulator's opencv_threads parameter")
    ap.add_argument(
        "--sim-param", action="append", default=[], metavar="NAME:=VALUE", help="extra simulator parameter (repeatable)"
    )
    ap.add_argument("--lockstep-only", action="store_true", help="skip the free-running run")
    args = ap.parse_args()

    load = os.getloadavg()[0]
    print(f"load average before the runs: {load:.2f} on {os.cpu_count()} cores (other load slows everything)")
    core = core_render_cost(args.seed)
    print(f"core render (no ROS, median): hand {core['hand']:.2f} ms, scene {core['scene']:.2f} ms")
    runs = [("lockstep, both cameras, acknowledged", True), ("free-running (no acks)", False)]
    for label, acks in runs[:1] if args.lockstep_only else runs:
        final, counts, wall = run(args.domain, args.sim_time, acks, args.seed, args.opencv_threads, args.sim_param)
        print(
            f"{label}: RTF {float(final['real_time_factor']):.2f} "
            f"(sim {float(final['sim_time']):.2f} s); "
            f"render median hand {float(final['render_ms_hand']):.2f} ms, "
            f"scene {float(final['render_ms_scene']):.2f} ms; frames sent hand {final['hand_frames']}, "
            f"scene {final['scene_frames']}, received hand {counts['hand']}, scene {counts['scene']}; "
            f"lockstep timeouts {final['lockstep_timeouts']}; wall time: computing "
            f"{100 * float(final['compute_fraction']):.0f} %, "
            f"publishing {100 * float(final['publish_fraction']):.0f} %, "
            f"waiting for acks {100 * float(final['ack_wait_fraction']):.0f} %; process wall {wall:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
