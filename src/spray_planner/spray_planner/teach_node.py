"""The teach-in teleop (`spray_teach_teleop`): jog the eye-in-hand camera over a leaf by keys, then record its s*.

Keys come from a terminal (single presses) or from stdin lines (a pipe, a test); '?' lists them (teach.py).
Each hand camera_info (published with each hand image, same stamp) is answered at once by a
geometry_msgs/TwistStamped in hand_camera_optical on /servo/twist_cmd, stamped with that frame's stamp: the
driver executes only twists answering a fresh frame, and in lockstep the simulator advances on the driver's
answer. The held jog, zero after a stop or a record key. Run it in the teach graph (spray_launch's teach.yaml:
no planner, so the teleop is the only source of twists; the driver stays the only path to the arm).

The record key stops the arm, waits `settle_time`, averages the next `record_frames` valid features of the leaf
blob (/perception/features, the one the moment extractor tracks, whole and fresh) and writes `output_file` with
the nozzle's height above the leaf: typed by the user (`h 0.126`, or `r 0.126`), or in the simulator its truth.
The planner reads that file with `taught_s_star_file` (teach.py: the file and the rule).
"""

from __future__ import annotations

import os
import queue
import signal
import sys

import numpy as np
from geometry_msgs.msg import PointStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from visualization_msgs.msg import MarkerArray

from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.ros import qos, topics
from spray_core.ros.conversions import camera_info_to_camera, stamp_to_ns
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import spin_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from spray_interfaces.msg import MomentFeatures

from .config import TeachConfig
from .teach import (
    HELP_TEXT,
    Jog,
    KeyReader,
    parse_key,
    save_taught,
    taught_nozzle_height_from_truth,
    teach_from_samples,
)

NODE_NAME = "teach_teleop"


class TeachTeleopNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diag = DiagnosticsReporter(self, "teach teleop")
        self.config = c = declare_config(self, TeachConfig)
        check_unknown_parameters(self, Params(to_values(c)).names(), diagnostics=self.diag)
        self.jog = Jog(c.speed, c.speed_step, c.max_speed)
        self.camera = None
        self.frame_stamp = None  # the newest hand frame's stamp (builtin_interfaces/Time)
        self.height: float | None = None  # typed, m
        self.recording: dict | None = None  # the record in progress
        self.quitting = False
        self.nozzle = None  # truth, odom
        self.leaves: list = []  # truth: (id, (x, y, z)) in odom
        self.records = 0
        self.pub_twist = self.create_publisher(TwistStamped, topics.TWIST_CMD, qos.COMMAND_QOS)
        self.create_subscription(CameraInfo, topics.HAND_INFO, self.on_camera_info, qos.SENSOR_QOS)
        self.create_subscription(MomentFeatures, topics.FEATURES, self.on_features, qos.COMMAND_QOS)
        if c.height_source == "truth":  # the simulator's: for teaching in the simulator only
            self.create_subscription(PointStamped, topics.truth_topic("nozzle"), self.on_nozzle, qos.TRUTH_QOS)
            self.create_subscription(MarkerArray, topics.truth_topic("leaves"), self.on_leaves, qos.LATCHED_QOS)
        mode = c.input if c.input != "auto" else ("terminal" if sys.stdin.isatty() else "lines")
        self.reader = KeyReader(mode)
        self.keys = self.reader.start()
        self.other_commanders = 0  # other publishers of the twist topic: the planner must not run beside
        self.create_timer(0.02, self.on_timer)
        self.get_logger().info(
            f"teach teleop: keys from {mode}, jog {c.speed:g} m/s, height {c.height_source}, "
            f"writes {os.path.abspath(c.output_file)}\n{HELP_TEXT}"
        )

    def _stamp_s(self, stamp) -> float:
        return stamp_to_ns(stamp) * 1e-9

    # --------------------------------------------------------------------------------------------- inputs
    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self.camera = camera_info_to_camera(msg)
        except InvalidInputError as exc:
            self.diag.error(f"bad hand camera_info: {exc}")
            return
        self.frame_stamp = msg.header.stamp
        self._publish_twist(self.jog.twist())

    def on_nozzle(self, msg: PointStamped) -> None:
        self.nozzle = (msg.point.x, msg.point.y, msg.point.z)

    def on_leaves(self, msg: MarkerArray) -> None:
        self.leaves = [
            (m.id, (m.pose.position.x, m.pose.position.y, m.pose.position.z)) for m in msg.markers if m.ns == "leaves"
        ]

    def on_features(self, msg: MomentFeatures) -> None:
        rec = self.recording
        if rec is None or self.frame_stamp is None:
            return
        t = self._stamp_s(msg.header.stamp)
        if t < rec["from"]:
            return  # still settling
        if msg.status != MomentFeatures.STATUS_OK:
            rec["why"] = (
                "the leaf touches the image border: jog it into the image"
                if msg.status == MomentFeatures.STATUS_TOUCHES_BORDER
                else "no leaf in the image"
            )
            return
        if self._stamp_s(self.frame_stamp) - t > self.config.max_features_age:
            rec["why"] = "features too old against the newest frame"
            return
        if rec["blob"] != msg.blob_id:  # another leaf: start the average again
            rec["blob"], rec["samples"] = msg.blob_id, []
        rec["samples"].append((msg.xg, msg.yg, msg.size, msg.enclosing_diameter))
        if len(rec["samples"]) >= self.config.record_frames:
            self._finish_record()

    # ---------------------------------------------------------------------------------------------- keys
    def on_timer(self) -> None:
        self._check_commanders()
        while True:
            try:
                line = self.keys.get_nowait()
            except queue.Empty:
                break
            if line is None:
                self.quitting = True
                break
            self._key(line)
        rec = self.recording
        if rec is not None and self.get_clock().now().nanoseconds * 1e-9 > rec["deadline"]:
            self._fail_record(f"no {self.config.record_frames} valid frames in time ({rec['why'] or 'no features'})")
        if self.quitting and self.recording is None:
            self.quitting = False
            self.get_logger().info(f"teach teleop: done, {self.records} record(s)")
            signal.raise_signal(signal.SIGTERM)  # spin_node's stop: on_shutdown sends the last zero twist

    def _key(self, line: str) -> None:
        try:
            key = parse_key(line)
        except InvalidInputError as exc:
            self.diag.warn(str(exc))
            self.get_logger().warning(str(exc))
            return
        if key is None:
            return
        self.jog.apply(key)
        if key.kind == "jog" and self.recording is not None:
            self._fail_record("cancelled: the arm moves again")
        if key.kind == "help":
            print(HELP_TEXT, flush=True)
        elif key.kind == "height":
            self.height = key.height
            self.get_logger().info(f"nozzle height above the leaf: {key.height:g} m")
        elif key.kind == "record":
            self._start_record(key.height)
        elif key.kind == "quit":
            self.quitting = True
        elif key.kind in ("faster", "slower"):
            self.get_logger().info(f"jog speed {self.jog.speed:.4f} m/s")
        if key.kind in ("jog", "stop", "record", "quit"):
            self._publish_twist(self.jog.twist())  # at once, answering the newest frame

    def _start_record(self, height: float | None) -> None:
        """`height`: typed with the key ('r 0.126'): this record's, whatever height_source says."""
        if height is not None:
            self.height = height
        source = "typed" if height is not None else self.config.height_source
        if source == "typed" and self.height is None:
            self._fail_record("no nozzle height: measure it and type 'h <m>' (or 'r <m>')")
            return
        if self.frame_stamp is None:
            self._fail_record("no hand camera frame yet")
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        self.recording = {
            "from": self._stamp_s(self.frame_stamp) + self.config.settle_time,
            "deadline": now + self.config.settle_time + self.config.record_timeout,
            "blob": None,
            "samples": [],
            "why": "",
            "source": source,
        }
        self.get_logger().info("recording: the arm stops, then the leaf's features are averaged")

    def _nozzle_height(self, source: str) -> float:
        if source == "typed":
            return self.height
        if self.nozzle is None:
            raise InvalidInputError("no /sim/truth/nozzle yet (height_source truth needs the simulator)")
        height, leaf = taught_nozzle_height_from_truth(self.nozzle, self.leaves)
        self.get_logger().info(f"truth: nozzle {height:.4f} m above leaf {leaf}")
        return height

    def _finish_record(self) -> None:
        rec, self.recording = self.recording, None
        try:
            source = rec["source"]
            taught = teach_from_samples(rec["samples"], self.camera, self._nozzle_height(source), source)
            path = save_taught(self.config.output_file, taught)
        except (InvalidInputError, OSError) as exc:
            self._fail_record(str(exc))
            return
        self.records += 1
        text = (
            f"taught s* saved to {path}: u*={taught.u:.1f} v*={taught.v:.1f} s3*={taught.s3:.1f} px, "
            f"d={taught.diameter * 1e3:.1f} mm, h-h1={taught.nozzle_height * 1e3:.1f} mm "
            f"({taught.height_factor:.3f} d)"
        )
        self.get_logger().info(text)
        self.diag.ok(text, file=str(path), height_factor=taught.height_factor)

    def _fail_record(self, why: str) -> None:
        self.recording = None
        self.diag.error(f"record failed: {why}")
        self.get_logger().error(f"record failed: {why}")

    # --------------------------------------------------------------------------------------------- output
    def _check_commanders(self) -> None:
        others = self.count_publishers(topics.TWIST_CMD) - 1
        if others > 0 and others != self.other_commanders:
            self.diag.error(
                f"{others} other publisher(s) of {topics.TWIST_CMD} (the planner?): the teleop sends nothing; teach "
                "with spray_launch's teach graph, which has no planner"
            )
        elif others <= 0 < self.other_commanders:
            self.diag.ok(f"the teleop is the only publisher of {topics.TWIST_CMD} again")
        self.other_commanders = max(others, 0)

    def _publish_twist(self, v: np.ndarray) -> None:
        if self.frame_stamp is None or self.other_commanders:
            return  # the driver takes only twists answering a frame; and two commanders would fight
        msg = TwistStamped()
        msg.header.stamp, msg.header.frame_id = self.frame_stamp, topics.HAND_CAMERA_OPTICAL
        msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(x) for x in v[:3])
        msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (float(x) for x in v[3:])
        self.pub_twist.publish(msg)

    def on_shutdown(self) -> None:
        self.reader.close()  # the terminal back to its settings
        self.jog.direction = np.zeros(3)
        self._publish_twist(self.jog.twist())


def main(args=None) -> int:
    return spin_node(TeachTeleopNode, args, config=TeachConfig)


if __name__ == "__main__":
    sys.exit(main())
