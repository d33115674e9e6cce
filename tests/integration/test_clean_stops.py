"""Clean stops: every node kind, started many times while it receives messages and stopped with SIGINT (what the
launcher sends first), exits 0 without a traceback (issue 14.10: a KeyboardInterrupt raised inside rclpy's
take_message became a RuntimeError, and the scene localizer and the evaluator exited 1 in 2 of ~14 stops).

The test's own publisher streams images, camera info, joint states and diagnostics at frame rates into a private
domain while a batch of nodes runs; each node is SIGINTed at a different moment after it is up.

Run: scripts/run.sh python -m pytest tests/integration/test_clean_stops.py -q
"""

import os
import random
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import CameraInfo, Image, JointState

from spray_core.ros import qos, topics
from spray_core.ros.process import child_env

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros2_ws" / "install"


def script(package: str, name: str) -> str:
    p = INSTALL / package / "lib" / package / name
    if not p.is_file():
        pytest.fail(f"{p} is not built (make setup)")  # the suite runs on the built workspace: no silent skip
    return str(p)


def command(kind: str, name: str, tmp_path: Path) -> list[str]:
    if kind == "scene_localizer":
        return [
            script("spray_perception", "scene_localizer"),
            "--ros-args",
            "-r",
            f"__node:={name}",
            "--params-file",
            str(ROOT / "src/spray_perception/config/perception.yaml"),
        ]
    if kind == "evaluator":
        return [
            script("spray_eval", "spray_evaluator"),
            "--ros-args",
            "-r",
            f"__node:={name}",
            "--params-file",
            str(ROOT / "src/spray_eval/config/evaluator.yaml"),
            "-p",
            f"output_dir:={tmp_path / name}",
        ]
    if kind == "moment_extractor":
        return [
            script("spray_perception", "moment_extractor"),
            "--ros-args",
            "-r",
            f"__node:={name}",
            "--params-file",
            str(ROOT / "src/spray_perception/config/perception.yaml"),
        ]
    if kind == "velocity_driver":
        return [
            script("spray_arm_driver", "velocity_driver"),
            "--ros-args",
            "-r",
            f"__node:={name}",
            "--params-file",
            str(ROOT / "src/spray_arm_driver/config/driver.yaml"),
        ]
    if kind == "simulator":  # realtime: it runs at once, publishing both cameras (default name: its params)
        return [
            script("spray_sim", "simulator"),
            "--ros-args",
            "--params-file",
            str(ROOT / "src/spray_sim/config/sim.yaml"),
            "-p",
            "mode:=realtime",
        ]
    if kind == "recorder":
        return [script("spray_bag", "record"), "-o", str(tmp_path / name), "--all"]
    if kind == "container":  # spray_launch.container with the EventsExecutor: callbacks run inside C++
        spec = tmp_path / f"{name}.container.yaml"
        spec.write_text(
            yaml.safe_dump(
                {
                    "container": name,
                    "executor": "events",
                    "components": [
                        {
                            "name": f"{name}_me",
                            "component": "spray_perception.moment_extractor_node:MomentExtractorNode",
                            "ros_args": [
                                "--ros-args",
                                "-r",
                                f"__node:={name}_me",
                                "--params-file",
                                str(ROOT / "src/spray_perception/config/perception.yaml"),
                            ],
                        }
                    ],
                }
            )
        )
        return [script("spray_launch", "container"), str(spec)]
    raise ValueError(kind)


UP = {
    "scene_localizer": "scene localizer:",
    "evaluator": "evaluator up",
    "moment_extractor": "moment extractor:",
    "velocity_driver": "velocity driver:",
    "simulator": "simulator ready",
    "recorder": "recording all topics",
    "container": "moment extractor:",
}


class Streamer:
    """Publishes scene and hand images, camera info, joint states and diagnostics from a thread until stopped."""

    def __init__(self, domain: int):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("clean_stop_streamer", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        n = self.node
        self.pubs = {
            "scene": n.create_publisher(Image, topics.SCENE_IMAGE, qos.SENSOR_QOS),
            "scene_info": n.create_publisher(CameraInfo, topics.SCENE_INFO, qos.SENSOR_QOS),
            "hand": n.create_publisher(Image, topics.ROOT.HAND_IMAGE, qos.SENSOR_QOS),
            "joints": n.create_publisher(JointState, topics.ROOT.JOINT_STATES, qos.SENSOR_QOS),
            "truth_joints": n.create_publisher(JointState, topics.truth_topic("joint_states"), 10),
            "diag": n.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.EVENT_QOS),
        }
        rng = np.random.default_rng(1)
        self.scene = Image(
            height=240,
            width=320,
            encoding="rgb8",
            step=960,
            data=rng.integers(0, 255, 320 * 240 * 3, dtype=np.uint8).tobytes(),
        )
        self.hand = Image(
            height=120,
            width=160,
            encoding="rgb8",
            step=480,
            data=rng.integers(0, 255, 160 * 120 * 3, dtype=np.uint8).tobytes(),
        )
        self.info = CameraInfo(width=320, height=240, distortion_model="plumb_bob", d=[0.0] * 5)
        self.diag = DiagnosticArray(
            status=[
                DiagnosticStatus(
                    name=f"n{k}", message="ok", values=[KeyValue(key=f"k{j}", value="v") for j in range(8)]
                )
                for k in range(40)
            ]
        )
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        i = 0
        while not self._stop.is_set():
            now = self.node.get_clock().now().to_msg()
            js = JointState(
                name=["waist", "shoulder", "elbow", "wrist"], position=[0.1, -0.5, 1.0, 0.0], velocity=[0.0] * 4
            )
            js.header.stamp = now
            self.pubs["joints"].publish(js)
            self.pubs["truth_joints"].publish(js)
            # many small messages with nested fields: the subscribers spend their time building them in Python
            # inside take_message, where a signal handler that raises did the harm
            self.pubs["scene_info"].publish(self.info)
            self.pubs["diag"].publish(self.diag)
            if i % 10 == 0:
                for key, img in (("scene", self.scene), ("hand", self.hand)):
                    img.header.stamp = now
                    self.pubs[key].publish(img)
            self.sent += 1
            i += 1
            self.ex.spin_once(timeout_sec=0.002)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def run_batch(kinds: list[str], domain: int, tmp_path: Path, round_no: int, rng: random.Random) -> list:
    procs = []
    for i, kind in enumerate(kinds):
        name = f"{kind}_{round_no}_{i}"
        log = open(tmp_path / f"{name}.log", "w+")  # noqa: SIM115 (closed below)
        p = subprocess.Popen(
            command(kind, name, tmp_path),
            env=child_env(domain, PYTHONUNBUFFERED=1),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        procs.append((kind, name, p, log))
    try:
        # each node up (its start line logged), then a while receiving, then SIGINT at its own moment
        end = time.monotonic() + 60
        pending = {name for _, name, _, _ in procs}
        while pending and time.monotonic() < end:
            for kind, name, p, log in procs:
                if name in pending and (p.poll() is not None or UP[kind] in Path(log.name).read_text()):
                    pending.discard(name)
            time.sleep(0.1)
        assert not pending, f"not up within 60 s: {pending}"
        order = list(procs)
        rng.shuffle(order)
        for _, _, p, _ in order:
            time.sleep(rng.uniform(0.05, 0.4))
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        results = []
        for kind, name, p, log in procs:
            try:
                code = p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                code = p.wait()
            results.append((kind, name, code, Path(log.name).read_text()))
        return results
    finally:
        for _, _, p, log in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            log.close()


def test_sigint_stops_every_node_kind_cleanly_many_times(tmp_path, ros_domain):
    """20 stops each of the scene localizer and the evaluator, 4 each of the moment extractor, the driver, the
    simulator, the recorder and a container (EventsExecutor), all while messages flow: exit code 0 and no
    traceback, every time."""
    rng = random.Random(14)
    streamer = Streamer(ros_domain)
    results = []
    try:
        for round_no in range(5):
            kinds = ["scene_localizer"] * 4 + ["evaluator"] * 4
            if round_no < 4:
                kinds += ["moment_extractor", "velocity_driver", "simulator", "recorder", "container"]
            results += run_batch(kinds, ros_domain, tmp_path, round_no, rng)
        sent = streamer.sent
    finally:
        streamer.close()
    assert sent > 100
    bad = [
        (kind, name, code, out[-3000:])
        for kind, name, code, out in results
        if code != 0 or "Traceback" in out or "RuntimeError" in out
    ]
    counts = {k: sum(1 for r in results if r[0] == k) for k in UP}
    assert counts == {
        "scene_localizer": 20,
        "evaluator": 20,
        "moment_extractor": 4,
        "velocity_driver": 4,
        "simulator": 4,
        "recorder": 4,
        "container": 4,
    }
    assert not bad, f"{len(bad)} of {len(results)} stops were not clean:\n" + "\n\n".join(
        f"--- {name} ({kind}): exit {code}\n{out}" for kind, name, code, out in bad
    )
