"""The teach-in end to end (issue 17 item 4): the teach graph (spray_launch's teach.yaml in lockstep: simulator over
one leaf, moment extractor, velocity driver, no planner) with the teleop `spray_teach_teleop` fed key lines on
its stdin. The test jogs the nozzle down until the simulator's truth has it 2.8 d above the leaf, stops, records
(the height from the truth, then once more typed with the key, as on a robot) and quits; the YAML must hold what
the simulator shows (the nozzle height, the leaf's diameter, the K, s* where the nozzle is over the centroid).
Then a short lockstep spray run (2 leaves) with the planner on that file still sprays both leaves, and the
planner said it used the taught pose.

Run: scripts/run.sh python -m pytest tests/integration/test_teach.py -q   (~1.5 min on a busy machine)
"""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from test_spray_run import spray_run  # the main job's runner (pytest puts this folder on sys.path)
from visualization_msgs.msg import MarkerArray

from spray_core.ros import qos, topics
from spray_core.ros.process import child_env, stop_process
from spray_planner.targeting import COMPUTED_POSE, HEIGHT_FACTOR, desired_features
from spray_planner.teach import load_taught

ROOT = Path(__file__).resolve().parents[2]
TEACH_PARAMS = ROOT / "src" / "spray_planner" / "config" / "teach.yaml"


class Truth:
    """The simulator's truth of the nozzle and the leaves, spun by the test."""

    def __init__(self, domain: int):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("teach_test_truth", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.nozzle, self.leaves = None, {}
        self.node.create_subscription(PointStamped, topics.truth_topic("nozzle"), self._nozzle, qos.TRUTH_QOS)
        self.node.create_subscription(MarkerArray, topics.truth_topic("leaves"), self._leaves, qos.LATCHED_QOS)

    def _nozzle(self, msg):
        self.nozzle = np.array([msg.point.x, msg.point.y, msg.point.z])

    def _leaves(self, msg):
        self.leaves = {m.id: m for m in msg.markers if m.ns == "leaves"}

    def height(self) -> float:
        """The nozzle's height above leaf 0's centroid."""
        return float(self.nozzle[2] - self.leaves[0].pose.position.z)

    def spin_until(self, done, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _send(proc, line: str) -> None:
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


def _teach(domain: int, tmp_path: Path) -> tuple[Path, dict]:
    """Run the teach graph and the teleop; jog, record, quit. (the YAML, the truth at the record)."""
    env = child_env(domain)
    graph = subprocess.Popen(
        [sys.executable, "scripts/launch.py", "teach", "--set", "mode=lockstep", "--set", f"log_dir={tmp_path}"],
        env=env,
        cwd=str(ROOT),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    out = tmp_path / "taught.yaml"
    teleop = subprocess.Popen(
        [sys.executable, "-m", "spray_planner.teach_node", "--ros-args", "--params-file", str(TEACH_PARAMS)]
        + ["-p", "height_source:=truth", "-p", f"output_file:={out}"],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    truth = Truth(domain)
    try:
        truth.spin_until(lambda: truth.nozzle is not None and 0 in truth.leaves, 90.0, "the simulator's truth")
        d = float(truth.leaves[0].scale.x)
        goal = HEIGHT_FACTOR * d
        start = truth.height()
        assert start > goal + 0.03, (start, goal)  # the ready pose is well above the spray pose
        for line in ("q", "q", "b"):  # a little faster, then down towards the leaf
            _send(teleop, line)
        truth.spin_until(lambda: truth.height() < goal + 0.002, 90.0, f"the nozzle at {goal:.3f} m")
        _send(teleop, "k")
        _send(teleop, "r")
        truth.spin_until(out.is_file, 30.0, f"{out}")
        at_record = {"height": truth.height(), "diameter": d, "start": start, "goal": goal}
        # the real robot's way too: the height measured and typed with the record key (here: the truth's + 5 mm)
        typed = tmp_path / "typed.yaml"
        out.rename(typed)
        _send(teleop, f"r {at_record['height'] + 0.005:.4f}")
        truth.spin_until(out.is_file, 30.0, f"{out} (typed height)")
        out.rename(typed_out := tmp_path / "taught_typed.yaml")
        typed.rename(out)
        at_record["typed_file"] = typed_out
        _send(teleop, "x")
        text, _ = teleop.communicate(timeout=20.0)
        assert teleop.returncode == 0, text
        assert "taught s* saved" in text and "2 record(s)" in text, text
        return out, at_record
    finally:
        truth.close()
        stop_process(teleop, timeout=5.0)
        stop_process(graph, timeout=20.0)


def test_teach_in_records_s_star_in_the_simulator_and_the_planner_sprays_with_it(ros_domain, tmp_path):
    path, at_record = _teach(ros_domain, tmp_path)
    taught = load_taught(path)
    print(f"taught {taught}, at the record {at_record}")
    # what the simulator shows: the height the test jogged to (the arm came to rest within a few mm of the stop),
    # the leaf's diameter from the image and that height, the simulator's K
    assert taught.height_source == "truth" and taught.frames == 5
    assert taught.nozzle_height == pytest.approx(at_record["height"], abs=0.001), at_record
    assert abs(taught.nozzle_height - at_record["goal"]) < 0.01, at_record
    assert taught.diameter == pytest.approx(at_record["diameter"], rel=0.03), at_record
    cam = taught.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 566.0, 566.0, 319.5, 239.5)
    # the nozzle was lowered straight over the leaf's centroid: the recorded centroid is near the computed s*
    # (the URDF's nozzle at that height; the leaf's centroid lies a few mm off the row's line of the ready pose)
    nominal = desired_features(cam, taught.diameter, taught.s3 / taught.enclosing_diameter, COMPUTED_POSE)
    assert np.max(np.abs(np.array([taught.u, taught.v]) - nominal[:2])) < 12.0, (taught, nominal)
    typed = load_taught(at_record["typed_file"])  # the same pose, the height typed 5 mm higher
    assert typed.height_source == "typed"
    assert typed.nozzle_height == pytest.approx(round(at_record["height"] + 0.005, 4), abs=1e-9)
    assert typed.diameter == pytest.approx(taught.diameter * typed.nozzle_height / taught.nozzle_height, rel=0.01)
    assert typed.u == pytest.approx(taught.u, abs=1.0) and typed.s3 == pytest.approx(taught.s3, rel=0.01)

    code, text, results, run_dir = spray_run(
        tmp_path,
        ros_domain,
        "--leaves",
        "2",
        "--speed",
        "0.12",
        "--seed",
        "2",
        "--scenario-set",
        "row.first_leaf_x=0.6",
        "--no-plots",
        "--set",
        f"planner.taught_s_star_file={path}",
        timeout=240.0,
    )
    assert code == 0, text
    assert results is not None and results["complete"], text
    print(f"spray run with the taught s*: {results['summary']}")
    assert results["summary"]["sprayed"] == 2, text
    log = (run_dir / "logs" / "control.log").read_text()
    assert f"taught s* from {path}" in log, log[-3000:]


def test_the_planner_refuses_a_bad_taught_file_at_its_start(ros_domain, tmp_path):
    bad = tmp_path / "taught.yaml"
    bad.write_text("taught_s_star: {version: 1, u: 300.0}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "spray_planner.planner_node", "--ros-args", "-p", f"taught_s_star_file:={bad}"],
        env=child_env(ros_domain),
        capture_output=True,
        text=True,
        timeout=60.0,
    )
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert f"invalid configuration: taught s* file {bad}: missing v, s3" in proc.stderr, proc.stderr
