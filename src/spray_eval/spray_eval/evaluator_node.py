"""The evaluator node: judges a spray run from the simulator's ground truth and writes `results.json`.

Subscribes the truth (`/sim/truth/leaves`, `spray_target`, `spray_error`, `joint_states`, `base_pose`), the
graph's nozzle command, task state, features and crops, and the simulator's `/diagnostics`; the logic is
`run_evaluation.RunEvaluation` (no rclpy). It writes `<output_dir>/results.json` when the simulator reports
`finished: ...` and again on shutdown (SIGINT/SIGTERM, through `spin_node`'s `on_shutdown`), so the file holds
every message received until the node was stopped. It never publishes anything but its own `/diagnostics`.

While the run goes on it appends to `<output_dir>/progress.jsonl` (JSON lines, what `spray_run` prints live):
each leaf's row of results.json as soon as its verdict is settled (`RunEvaluation.settled_leaves`; the rest when
the simulator finishes), and every `PROGRESS_PERIOD_S` of wall time the run's sim time and leaves judged.

    scripts/run.sh ros2_ws/install/spray_eval/lib/spray_eval/spray_evaluator --ros-args -p output_dir:=out/x
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from spray_core.config import to_values
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import stamp_to_sec
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import CropArray, MomentFeatures, SprayTaskState

from .config import EvaluatorConfig
from .run_evaluation import LeafInfo, best_leaf_rows, merge_arm_results, parse_leaf_text, quaternion_matrix

NODE_NAME = "evaluator"
# The evaluator is no lockstep ack: on a busy machine it may fall behind for a moment and must not lose a sample.
AUDIT_QOS = qos.AUDIT_QOS
RESULTS_FILE = "results.json"
PROGRESS_FILE = "progress.jsonl"
PROGRESS_PERIOD_S = 1.0  # wall s between progress records (a steady timer: it runs while sim time stalls too)
SIMULATOR_STATUS = "simulator: simulator"  # the DiagnosticStatus name of the simulator's main status


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float, allow_nan=False))
    os.replace(tmp, path)


class EvaluatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "evaluator")
        self.config = declare_config(self, EvaluatorConfig)
        self.p = Params(to_values(self.config))  # the same values by parameter name
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        self.out_dir = Path(self.p.output_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # each arm judged on its own: its truth (the first arm's under /sim/truth, another's under
        # /sim/truth/<arm>), its nozzle, task and features; the row, the platform and the crops are every arm's
        arms = RobotGeometry.load(self.p.robot_geometry or None).arms
        self.arm_names = [a.name for a in arms]
        self.evs = [self.config.evaluation() for _ in arms]
        self.ev = self.evs[0]
        T = topics.truth_topic
        sub = self.create_subscription
        sub(MarkerArray, T("leaves"), self.on_leaves, qos.LATCHED_QOS)
        sub(PoseStamped, T("base_pose"), self.on_base_pose, AUDIT_QOS)
        sub(CropArray, topics.CROPS, self.on_crops, AUDIT_QOS)
        for k, (arm, ev) in enumerate(zip(arms, self.evs, strict=True)):
            truth = functools.partial(topics.arm_truth_topic, arm.name, k)
            at = topics.ArmTopics(arm.namespace)
            sub(PointStamped, truth("spray_target"), lambda m, ev=ev: self.on_target(m, ev), AUDIT_QOS)
            sub(Vector3Stamped, truth("spray_error"), lambda m, ev=ev: self.on_error(m, ev), AUDIT_QOS)
            sub(JointState, truth("joint_states"), lambda m, ev=ev: self.on_joints(m, ev), AUDIT_QOS)
            sub(Bool, at.NOZZLE, lambda m, ev=ev: self.on_nozzle(m, ev), AUDIT_QOS)
            sub(SprayTaskState, at.TASK_STATE, lambda m, ev=ev: self.on_task_state(m, ev), AUDIT_QOS)
            sub(MomentFeatures, at.FEATURES, lambda m, ev=ev: self.on_features(m, ev), AUDIT_QOS)
        sub(DiagnosticArray, topics.DIAGNOSTICS, self.on_diagnostics, AUDIT_QOS)
        self.written = 0
        self.progress_path = self.out_dir / PROGRESS_FILE
        self.reported: set[int] = set()  # leaves whose row is in the progress file
        self.create_timer(PROGRESS_PERIOD_S, self.report_progress, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"evaluator up: results into {self.out_dir / RESULTS_FILE}")

    # ------------------------------------------------------------------------------------------ inputs
    def _bad(self, what: str, exc: Exception) -> None:
        self.ev.errors[what] += 1
        self.diag.error(f"{what}: {exc}")

    def on_leaves(self, msg: MarkerArray) -> None:
        leaves = []
        try:
            for m in msg.markers:
                if m.ns != "leaves":
                    continue
                v = parse_leaf_text(m.text)
                p = m.pose.position
                leaves.append(LeafInfo(v["id"], v["d"], v["h1"], v["h"], (p.x, p.y, p.z)))
        except ValueError as exc:
            self._bad("bad leaf marker", exc)
            return
        fresh = [ev.set_leaves(leaves) for ev in self.evs]  # every arm judges the same row
        if fresh[0]:
            self.get_logger().info(f"row of {len(leaves)} leaves received")

    def on_target(self, msg: PointStamped, ev=None) -> None:
        p = msg.point
        (ev or self.ev).spray_target(stamp_to_sec(msg.header.stamp), (p.x, p.y, p.z))

    def on_error(self, msg: Vector3Stamped, ev=None) -> None:
        (ev or self.ev).spray_error(stamp_to_sec(msg.header.stamp), msg.vector.y, msg.vector.z)

    def on_joints(self, msg: JointState, ev=None) -> None:
        try:
            (ev or self.ev).joint_state(stamp_to_sec(msg.header.stamp), msg.name, list(msg.position))
        except ValueError as exc:
            self._bad("bad true joint state", exc)

    def on_base_pose(self, msg: PoseStamped) -> None:
        o, p = msg.pose.orientation, msg.pose.position
        try:
            T = np.eye(4)
            T[:3, :3] = quaternion_matrix(o.x, o.y, o.z, o.w)
        except ValueError as exc:
            self._bad("bad base pose", exc)
            return
        T[:3, 3] = (p.x, p.y, p.z)
        for ev in self.evs:
            ev.base_pose(stamp_to_sec(msg.header.stamp), T)

    def on_nozzle(self, msg: Bool, ev=None) -> None:
        (ev or self.ev).nozzle(bool(msg.data))

    def on_task_state(self, msg: SprayTaskState, ev=None) -> None:
        (ev or self.ev).task_state(
            stamp_to_sec(msg.header.stamp), msg.state, msg.reason, int(msg.crop_id), bool(msg.nozzle_open)
        )

    def on_features(self, msg: MomentFeatures, ev=None) -> None:
        (ev or self.ev).features(stamp_to_sec(msg.header.stamp), msg.status == MomentFeatures.STATUS_OK)

    def on_crops(self, msg: CropArray) -> None:
        crops = [(c.id, (c.position.x, c.position.y, c.position.z)) for c in msg.crops]
        for ev in self.evs:
            ev.crops(stamp_to_sec(msg.header.stamp), crops)

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name != SIMULATOR_STATUS:
                continue
            values = {}
            for kv in st.values:
                try:
                    number = float(kv.value)
                except ValueError:
                    values[kv.key] = kv.value
                else:  # "nan" (a figure not measured in this mode) is legal here, and null in results.json
                    values[kv.key] = number if math.isfinite(number) else None
            for ev in self.evs:
                ev.simulator_diagnostics(st.message, values)
            if st.message.startswith("finished"):
                self.write("simulator finished")

    # ----------------------------------------------------------------------------------------- output
    def _append_progress(self, records: list[dict]) -> None:
        with open(self.progress_path, "a") as f:  # one write per batch, whole lines: a reader never sees half
            f.write("".join(json.dumps(r, default=float, allow_nan=False) + "\n" for r in records))

    def _leaf_records(self, rows: list[dict], ids) -> list[dict]:
        new = [r for r in rows if r["id"] in set(ids) - self.reported]
        self.reported.update(r["id"] for r in new)
        for r in new:
            verdict = "effective" if r["effective"] else ("sprayed, ineffective" if r["sprayed"] else "missed")
            self.get_logger().info(f"leaf {r['id']}: {verdict} {r['reason']}".rstrip())
        return [{"leaf": r, "sim_time": self.sim_time()} for r in new]

    def sim_time(self) -> float | None:
        """Seconds of the run so far by the truth's stamps (sim time in lockstep)."""
        ev = self.ev
        return None if ev.first_t is None else round(ev.latest_t - ev.first_t, 3)

    def report_progress(self) -> None:
        """Newly settled leaves and the run's progress into the progress file and on /diagnostics."""
        # several arms: a leaf is settled when every arm has judged it (another may still spray it)
        settled = sorted(set.intersection(*(set(ev.settled_leaves()) for ev in self.evs)))
        records = self._leaf_records(self._leaf_rows(), settled) if set(settled) - self.reported else []
        progress = {"sim_time": self.sim_time(), "judged": len(self.reported), "leaves": len(self.ev.leaves)}
        records.append({"progress": progress})
        try:
            self._append_progress(records)
        except OSError as exc:
            self.diag.error(f"cannot write {self.progress_path}: {exc}")
        self.diag.ok(f"{progress['judged']}/{progress['leaves']} leaves judged", **progress)

    def _leaf_rows(self) -> list[dict]:
        if len(self.evs) == 1:
            return self.ev.leaf_rows()
        docs = {name: {"leaves": ev.leaf_rows()} for name, ev in zip(self.arm_names, self.evs, strict=True)}
        return best_leaf_rows(docs)

    def results(self) -> dict:
        """results.json: the one arm's document, or the arms' merged (`run_evaluation.merge_arm_results`)."""
        if len(self.evs) == 1:
            return self.ev.results()
        return merge_arm_results({name: ev.results() for name, ev in zip(self.arm_names, self.evs, strict=True)})

    def write(self, why: str) -> Path:
        path = self.out_dir / RESULTS_FILE
        res = self.results()
        write_json_atomic(path, res)
        final = self._leaf_records(res["leaves"], [r["id"] for r in res["leaves"]])  # all final now
        if final:
            try:
                self._append_progress(final)
            except OSError as exc:
                self.diag.error(f"cannot write {self.progress_path}: {exc}")
        self.written += 1
        s = res["summary"]
        self.get_logger().info(
            f"results ({why}): {s.get('effective', 0)}/{s.get('leaves', 0)} effective, "
            f"{s.get('sprayed', 0)} sprayed, nozzle open without target {res['nozzle_open_without_target']}, "
            f"min joint margin {res['min_joint_margin']} rad -> {path}"
        )
        return path

    def on_shutdown(self) -> None:
        self.write("shutdown")


def main(args=None) -> int:
    return spin_node(EvaluatorNode, args, config=EvaluatorConfig)


if __name__ == "__main__":
    sys.exit(main())
