"""The main job end to end: `python -m spray_eval.spray_run` runs the whole graph (simulator, perception, planner,
driver, evaluator) through the launcher's supervisor and reads the evaluator's results.json.

- lockstep, 5 leaves at a constant 0.12 m/s with the default scenario's jolts, potential field: every leaf
  sprayed, as many effective sprays as the same cores give in one process (spray_eval.closed_loop, same seed and
  scenario) less at most one, no joint past its range (true joints, /sim/truth/joint_states), the nozzle never
  open without a tracked target;
- realtime, 3 leaves with the first one close to the start (< 30 s of sim time), on the machine as it is and with
  one busy process beside the graph: what must hold on a busy machine (the row completed, frames answered, the
  safety properties below), and at least one spray when the simulator could keep up (under a tenth of the hand
  frames dropped; the figures are printed either way), not effectiveness rates (the realtime benchmark's job).

Safety, asserted in every mode and never excused: no joint on its hard stop (the simulator's own count of
hard-stop hits is 0 and no true joint sample reaches the end of its range: the simulator clamps the joints, so
"past the range" alone could not fail), no stale command executed (the simulator's count: a command sent (realtime;
acting, lockstep) more than two frame periods after its frame, other than a braking one), the nozzle never open
without a tracked target.

First, the evaluator node alone on synthetic messages: results.json at the simulator's `finished` status and
again on SIGTERM (on_shutdown), the spray attributed to the leaf, a nozzle left open without features counted.

Run: scripts/run.sh python -m pytest tests/integration/test_spray_run.py -q   (~1.5 min)
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import Marker, MarkerArray

from spray_core.arm_model import ACTIVE_JOINTS, Q_MAX, Q_MIN
from spray_core.ros import qos, topics
from spray_core.ros.conversions import ns_to_stamp
from spray_core.ros.process import child_env, stop_process
from spray_eval import closed_loop
from spray_eval import spray_run as spray_run_module
from spray_interfaces.msg import MomentFeatures, SprayTaskState

ROOT = Path(__file__).resolve().parents[2]


def test_evaluator_node_on_synthetic_messages_writes_results_at_the_end_and_on_sigterm(ros_domain, tmp_path):
    domain, dt = ros_domain, 1.0 / 30.0
    out = tmp_path / "eval"
    proc = subprocess.Popen(
        [sys.executable, "-m", "spray_eval.evaluator_node", "--ros-args", "-p", f"output_dir:={out}"],
        env=child_env(domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("fake_graph", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    T = topics.truth_topic
    # The stack's profiles with a deep writer history: the burst below is faster than the graph's 30 Hz, and a
    # KEEP_LAST depth-10 writer may overwrite samples a busy reader has not acknowledged yet.
    deep = qos.AUDIT_QOS
    pub = {
        "leaves": node.create_publisher(MarkerArray, T("leaves"), qos.LATCHED_QOS),
        "target": node.create_publisher(PointStamped, T("spray_target"), deep),
        "error": node.create_publisher(Vector3Stamped, T("spray_error"), deep),
        "joints": node.create_publisher(JointState, T("joint_states"), deep),
        "pose": node.create_publisher(PoseStamped, T("base_pose"), deep),
        "features": node.create_publisher(MomentFeatures, topics.ROOT.FEATURES, deep),
        "nozzle": node.create_publisher(Bool, topics.ROOT.NOZZLE, deep),
        "state": node.create_publisher(SprayTaskState, topics.ROOT.TASK_STATE, deep),
        "diag": node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, deep),
    }
    leaves = {0: (1.2, -0.32, 0.10, 0.04), 1: (1.7, -0.36, 0.15, 0.05)}
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end and any(p.get_subscription_count() == 0 for p in pub.values()):
            ex.spin_once(timeout_sec=0.05)
        assert all(p.get_subscription_count() > 0 for p in pub.values()), "the evaluator did not subscribe"
        # Our writers see the evaluator's readers first; each reader matches our writer a moment later (DDS
        # discovery is per side) and, reliable but volatile, drops what came before: on a loaded machine (a full
        # make test) the first 0.4 s of features were lost once that way. Let both sides settle.
        settle = time.monotonic() + 1.0
        while time.monotonic() < settle:
            ex.spin_once(timeout_sec=0.05)
        arr = MarkerArray()
        for i, (x, y, h1, d) in leaves.items():
            m = Marker(ns="leaves", id=i, type=Marker.CYLINDER, text=f"id={i} d={d} h1={h1} h={h1 + 2.8 * d}")
            m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, h1
            arr.markers.append(m)
        pub["leaves"].publish(arr)
        mid = [float(v) for v in (Q_MIN + Q_MAX) / 2]
        for k in range(60):  # 2 s: leaf 0 sprayed on frames 10..24, then the features stop with the nozzle open
            stamp = ns_to_stamp(int(round(k * dt * 1e9)))
            x, y, h1, _ = leaves[0] if k < 40 else leaves[1]
            tgt = PointStamped()
            tgt.header.stamp, tgt.point.x, tgt.point.y, tgt.point.z = stamp, x, y, h1
            err = Vector3Stamped()
            err.header.stamp, err.vector.y, err.vector.z = stamp, 0.03, 0.01
            js = JointState(name=list(ACTIVE_JOINTS), position=mid)
            js.header.stamp = stamp
            pose = PoseStamped()
            pose.header.stamp, pose.pose.orientation.w = stamp, 1.0
            for key, msg in (("target", tgt), ("error", err), ("joints", js), ("pose", pose)):
                pub[key].publish(msg)
            if k < 50:
                f = MomentFeatures(status=MomentFeatures.STATUS_OK)
                f.header.stamp = stamp
                pub["features"].publish(f)
                is_open = 10 <= k < 25 or k >= 45  # reopened at 45, then the features stop at 50
                pub["nozzle"].publish(Bool(data=is_open))
                st = SprayTaskState(
                    state="SPRAY" if is_open else "TARGET", reason="synthetic", crop_id=-1, nozzle_open=is_open
                )
                st.header.stamp = stamp
                pub["state"].publish(st)
            ex.spin_once(timeout_sec=0.005)
            time.sleep(0.005)
        status = DiagnosticStatus(
            name="simulator: simulator",
            message="finished: synthetic row done",
            values=[KeyValue(key="joint_limit_hits", value="0"), KeyValue(key="command_age_ms_median", value="nan")],
        )
        pub["diag"].publish(DiagnosticArray(status=[status]))
        results_file = out / "results.json"
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not results_file.is_file():
            ex.spin_once(timeout_sec=0.05)
        assert results_file.is_file(), "no results.json after the simulator's finished status"
        first = json.loads(results_file.read_text())
        pub["nozzle"].publish(Bool(data=False))
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        code = stop_process(proc, timeout=10.0)
        output = proc.stdout.read()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert code == 0, output
    assert "results (shutdown)" in output, output
    res = json.loads((out / "results.json").read_text())
    assert first["complete"] and res["complete"] and first["finished"] == "finished: synthetic row done"
    assert res["simulator_status"]["command_age_ms_median"] is None  # a NaN figure is null, never a crash
    by_id = {lf["id"]: lf for lf in res["leaves"]}
    assert by_id[0]["effective"] and by_id[0]["sprays"] == 1 and by_id[0]["max_horizontal"] == pytest.approx(0.03)
    assert not by_id[1]["effective"] and by_id[1]["sprayed"]  # open from frame 45 on, over leaf 1 from frame 40
    assert res["nozzle_open_without_target"] == 1, res["nozzle_open_without_target_events"]
    assert res["joint_samples"] == 60 and res["joint_samples_out_of_range"] == 0
    assert res["counts"]["truth_samples"] == 60 and res["counts"]["features"] == 50
    assert [e["state"] for e in res["task_log"]] == ["TARGET", "SPRAY", "TARGET", "SPRAY"]
    # progress.jsonl: the run's progress each second, and each leaf's row once, the one results.json got when
    # the simulator finished (no crop ids here: nothing is settled before the end)
    records = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    rows = [r["leaf"] for r in records if "leaf" in r]
    assert sorted(r["id"] for r in rows) == [0, 1] and rows == first["leaves"]
    progress = [r["progress"] for r in records if "progress" in r]
    assert progress and progress[-1]["leaves"] == 2 and progress[-1]["sim_time"] == pytest.approx(59 * dt, abs=1e-3)


def spray_run(tmp_path: Path, domain: int, *args, timeout: float = 300.0):
    """Run the main job; (exit code, console text, results dict or None, run directory)."""
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "spray_eval.spray_run",
            "--out",
            str(out),
            "--domain",
            str(domain),
            "--no-record",
            *args,
        ],
        env=child_env(domain),
        cwd=str(ROOT),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        text, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop_process(proc, timeout=20.0)  # SIGTERM: the supervisor stops its nodes
        text = proc.stdout.read() if proc.stdout else ""
        pytest.fail(f"spray_run did not end within {timeout} s:\n{text[-3000:]}")
    runs = sorted(out.glob("*_spray_run*"))
    assert len(runs) == 1, f"expected one run directory in {out}: {runs}\n{text}"
    results_path = runs[0] / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else None
    return proc.returncode, text, results, runs[0]


def assert_safe(results: dict, text: str, nozzle_opened: bool = True) -> None:
    """The safety properties (module docstring): no joint on its hard stop, no stale command executed, the nozzle
    never open without a tracked target. A failure names when and which joint."""
    margins = {n: m["min_margin"] for n, m in results["joint_margins"].items()}
    assert results["joint_samples"] > 100, text
    assert results["joint_samples_out_of_range"] == 0, (margins, text)
    status = results["simulator_status"]
    t0 = results.get("first_stamp") or 0.0
    at_stop = {
        n: round(m["at"] - t0, 2)
        for n, m in results["joint_margins"].items()
        if m["min_margin"] is None or m["min_margin"] <= 0.0
    }
    assert status.get("joint_limit_hits") == 0 and not at_stop, (
        f"a joint reached its hard stop (margin 0 at {at_stop} s into the run; simulator joint_limit_hits "
        f"{status.get('joint_limit_hits')})\n{text}"
    )
    # what the stack sent stale: executed, or refused by the arm's controller (which would hide it otherwise)
    stale_sent = (status.get("stale_commands"), status.get("stale_commands_refused"))
    assert stale_sent == (0, 0), (f"stale commands sent (executed, refused by the arm): {stale_sent}", text)
    if nozzle_opened:
        assert results["nozzle_open_checks"] > 0, text  # the check ran while the nozzle was open
    assert results["nozzle_open_without_target"] == 0, (results["nozzle_open_without_target_events"], text)


def test_lockstep_five_leaves_with_jolts_sprays_at_least_four_effectively(ros_domain, tmp_path):
    code, text, results, run_dir = spray_run(
        tmp_path, ros_domain, "--leaves", "5", "--speed", "0.12", "--seed", "1", "--method", "potential_field"
    )
    assert code == 0, text
    assert results is not None and results["complete"], text
    assert len(results["leaves"]) == 5
    # The nodes in lockstep do what their cores do in one process, within a leaf (the scene localizer is not in
    # the lockstep loop, so a run's timing is not exactly the closed loop's). Not an absolute count: on 5 leaves
    # that is a lottery of which sprays the jolts hit (this seed's leaves 1 and 3 are sprayed 0.11-0.13 d off the
    # centroid in the closed loop, where the code before session 6 gave 3 of 5 too; 5 of 5 without the jolts).
    reference = closed_loop.run(
        closed_loop.LoopConfig(
            seed=1,
            overrides={"row": {"num_leaves": 5}, "platform": {"speed_profile": {"type": "constant", "speed": 0.12}}},
        )
    )
    assert results["summary"]["sprayed"] == 5, text
    assert results["summary"]["effective"] >= reference.summary["effective"] - 1, (reference.summary, text)
    assert results["summary"]["worst_horizontal"] < 0.2, text
    assert_safe(results, text)
    status = results["simulator_status"]
    assert status["lockstep_timeouts"] == 0 and status["hand_frames"] > 0, status
    # the evaluator saw (nearly) every truth sample (30 Hz, like the hand frames) and every planner answer
    counts = results["counts"]
    # ... from the first frame on: the simulator waits for the evaluator's subscriptions (startup_wait_for_nodes)
    assert results["first_stamp"] <= 0.1, results["first_stamp"]
    assert counts["truth_samples"] >= 0.95 * status["hand_frames"], (counts, status)
    assert counts["task_states"] >= 0.95 * status["hand_frames"], (counts, status)
    assert results["input_errors"] == {}, results["input_errors"]
    # the default scenario has jolts: the run's scenario file keeps them and sets the constant speed
    scenario = (run_dir / "scenario.yaml").read_text()
    assert "constant" in scenario and "jolts" not in scenario
    assert (run_dir / "errors.png").is_file() and (run_dir / "report.txt").is_file()
    # each leaf's line printed live (the final table's line, with the time) before the final table, none revised
    lines = text.splitlines()
    for line in spray_run_module.report_lines(results, 0.0)[:5]:
        assert any(x.endswith(f" s] {line}") for x in lines) and line in lines, (line, text)
    assert "verdict changed" not in text
    assert "summary: " in text and f"run directory: {run_dir}" in text


def test_lockstep_two_leaves_through_distorting_lenses_still_sprays(ros_domain, tmp_path):
    """Both simulated cameras behind a wide-angle plumb_bob lens (--scenario-set: the simulator renders through
    it and publishes D in camera_info; the perception nodes rectify): both leaves are still sprayed."""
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
        "cameras.hand.distortion=[-0.28, 0.09, 0.0012, -0.0008, -0.012]",
        "--scenario-set",
        "cameras.scene.distortion=[-0.2, 0.05, 0.0, 0.0, 0.0]",
    )
    assert code == 0, text
    assert results is not None and results["complete"], text
    assert "-0.28" in (run_dir / "scenario.yaml").read_text()  # the lens reached the simulator
    # ... its camera_info carried D, and both perception nodes rectified their images with it
    for log, d in (("control.log", "D=[-0.28, 0.09"), ("scene_localizer.log", "D=[-0.2, 0.05")):
        node_log = (run_dir / "logs" / log).read_text()
        assert "images rectified" in node_log and d in node_log, node_log[-2000:]
    assert results["summary"]["sprayed"] == 2, text
    assert results["summary"]["worst_horizontal"] < 0.2, text
    assert_safe(results, text)
    # (lockstep timeouts are not judged here: rectifying both cameras adds 10-20 ms a frame, which a loaded
    # machine turned into 3 timeouts once; the lens's effect is what this test is about)


def test_lockstep_two_arms_share_the_row_and_both_spray(ros_domain, tmp_path):
    """Two arms in a line (robot_two_arms.yaml): each chain in its arm's namespace, the crop scheduler sharing the
    scene camera's crops out; at 0.45 m/s the front arm alone cannot keep up (the closed loop, same seed: 5 of 6
    with both arms, the rear one spraying 2). Both arms spray, every arm is safe, each crop went to one arm."""
    code, text, results, run_dir = spray_run(
        tmp_path,
        ros_domain,
        *("--leaves", "6", "--speed", "0.45", "--seed", "1", "--set", "robot_geometry=robot_two_arms.yaml"),
        timeout=400.0,
    )
    assert code == 0, text
    assert results is not None and results["complete"], text
    assert set(results["arms"]) == {"arm_front", "arm_rear"}, text
    by_arm = {
        name: sum(1 for lf in results["leaves"] if lf["effective"] and lf["arm"] == name) for name in results["arms"]
    }
    assert by_arm["arm_front"] >= 1 and by_arm["arm_rear"] >= 1, (by_arm, text)
    assert results["summary"]["effective"] >= 4, text  # the closed loop: 5
    for name, doc in results["arms"].items():  # each arm's own truth: joints, stale commands, nozzle
        assert_safe({**doc, "simulator_status": results["simulator_status"]}, f"{name}:\n{text}")
    assert results["simulator_status"]["arms"] == 2 and results["simulator_status"]["lockstep_timeouts"] == 0
    # the scheduler's audit: every crop to one arm at a time, the decisions with their reasons
    log = (run_dir / "logs" / "crop_scheduler.log").read_text()
    assert "-> arm_front" in log and "-> arm_rear" in log and "conflict" not in log, log[-3000:]
    assert "by arm_rear" in text  # the report names the arm of each spray


@pytest.mark.parametrize("busy", [0, 1], ids=["as_it_is", "one_busy_process"])
def test_realtime_short_run_of_the_full_graph(ros_domain, tmp_path, busy):
    # 3 leaves from 0.8 m, 0.45 m apart: about 14 s of sim time; three chances for the one spray asserted
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    try:
        code, text, results, _ = spray_run(
            tmp_path,
            ros_domain,
            "--mode",
            "realtime",
            "--leaves",
            "3",
            "--scenario-set",
            "row.first_leaf_x=0.8",
            "--scenario-set",
            "row.spacing=[0.45, 0.45]",
            timeout=150.0,
        )
    finally:
        for hog in hogs:
            stop_process(hog, timeout=2.0)
    assert code == 0, text
    assert results is not None and results["complete"], text
    status = results["simulator_status"]
    assert status["mode"] == "realtime" and status["sim_time"] < 30.0, status
    published, dropped = status["hand_frames"], status["hand_frames_dropped"]
    assert published > 100 and status["commands"] > 0.5 * published, status  # the frames were answered
    counts = results["counts"]
    assert counts["features"] > 0.5 * published and counts["task_states"] > 0, counts
    assert_safe(results, text, nozzle_opened=False)
    figures = (
        f"load {os.getloadavg()[0]:.1f}, {dropped} of {published + dropped} hand frames dropped, "
        f"{status['stalls']} stalls, {results['summary']['sprayed']} sprayed"
    )
    print(figures)
    if dropped < 0.1 * (published + dropped):  # the simulator kept up: the stack must have sprayed
        assert results["summary"]["sprayed"] >= 1 and counts.get("nozzle_openings", 0) >= 1, (figures, text)
