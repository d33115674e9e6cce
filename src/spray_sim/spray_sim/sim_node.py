"""The simulator node (console script `simulator`): a thin ROS shell over `spray_sim.simulation.Simulation`.

Publishes both cameras (image_raw + camera_info), /joint_states with odom -> base_link on /tf (the simulated
robot's odometry), /clock (lockstep) and the ground truth under
/sim/truth/ (`truth_messages.py`, the package README); subscribes /arm/joint_velocity_cmd and /spray/nozzle.

Modes (parameter `mode`):
* `lockstep`: publishes /clock (the node's own clock stays the wall clock: use_sim_time is not used) and, after
  each eye-in-hand frame, waits until every ack topic answered it (`lockstep.py`; the joint commands' stamps are
  read from the commands themselves, other ack topics raw from their CDR bytes), or `lockstep_timeout` wall
  seconds (counted, on /diagnostics); without a joint command the arm is stopped and the nozzle closed at once.
  The next frame is already computed (rendered) while the graph answers, and published once it has.
  `lockstep_ack_topics: [""]` (or []) free-runs as fast as it can.
* `realtime`: sim time follows the wall clock; stamps are wall time; commands act on arrival. The world does not
  wait (`pacing.py`): frames whose successor is already due are dropped (counted), stalls reported at ERROR.

Commands are checked before they act or acknowledge anything (`commands.py`); a rejected one acknowledges no
frame. Watchdogs of their own stop the arm (`command_timeout`) and close the nozzle (`nozzle_timeout`) when their
commands stop; what the arm and the valve did is published on /sim/truth/events. The node exits 0 after a final
/diagnostics status when the platform has passed the last leaf (+ end_margin) or `max_sim_time` is reached.
"""

from __future__ import annotations

import sys
import threading
import time

import cv2
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool, Float64
from visualization_msgs.msg import MarkerArray

from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.ros import qos, topics
from spray_core.ros.conversions import ns_to_stamp, stamp_to_ns
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import run_node
from spray_core.ros.params import Params, check_unknown_parameters, declare_config
from tf2_msgs.msg import TFMessage

from . import truth_messages as tm
from .commands import CommandTiming, joint_velocities
from .config import SimulatorConfig
from .lockstep import (
    RECORDER_MISSES,
    AckGate,
    ack_topics,
    run_pipelined,
    startup_needs,
    startup_ready,
    startup_wanted,
    wait_until,
)
from .nozzle import NozzleValve
from .pacing import RealtimePacer, RenderLead, next_action
from .ros_io import CommandReader, NodeGraph, Outbox, RawAckSubscriptions, SceneWorker
from .simulation import Simulation


def _with_arm(callback, arm: int):
    """A (msg, info) subscription callback of one arm (rclpy passes the info to a callback of two parameters)."""

    def cb(msg, info):
        return callback(msg, info, arm)

    return cb


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("simulator", **kwargs)
        self.config = declare_config(self, SimulatorConfig)
        self.p = p = Params(to_values(self.config))  # the same values by parameter name
        self.diag = DiagnosticsReporter(self, "simulator")
        self.cmd_diag = DiagnosticsReporter(self, "commands", publisher=self.diag.publisher)
        self.ack_diag = DiagnosticsReporter(self, "lockstep", publisher=self.diag.publisher)
        self.pacing_diag = DiagnosticsReporter(self, "realtime", publisher=self.diag.publisher)
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        cv2.setNumThreads(int(p.opencv_threads))
        self.sim = Simulation(self.config.scenario(), self.config.sim)
        # each arm's topics in its namespace (one arm: the root's); the robot's (clock, scene camera, /tf) shared
        self.arm_topics = [topics.ArmTopics(a.name) for a in self.sim.arms]
        self.arm_namespaces = [a.namespace for a in self.arm_topics]
        self.cmd_topics = [a.JOINT_VELOCITY_CMD for a in self.arm_topics]
        self.lockstep = p.mode == "lockstep"
        frame_acks, scene_acks, recorder = (
            ack_topics(
                topics.each_arm_topics(p.lockstep_ack_topics, self.arm_namespaces),
                topics.each_arm_topics(p.lockstep_scene_ack_topics, self.arm_namespaces),
                p.recorder_progress_topic if p.lockstep_wait_for_recorder else "",
                p.publish_scene_camera,
            )
            if self.lockstep
            else ([], [], "")
        )
        self._cond = threading.Condition()  # the simulation, the valve, the timing and the ack table
        self.gate = AckGate(
            frame_acks, scene_acks, control_topic=self.cmd_topics, recorder_topic=recorder, cond=self._cond
        )
        self.timing = CommandTiming(self.lockstep, p.future_stamp_tolerance, self.sim.command_effective_ns)
        self.valves = [NozzleValve(p.nozzle_timeout) for _ in self.sim.arms]  # each nozzle, with its own deadman
        self.valve = self.valves[0]
        self.pacer = RealtimePacer(int(round(p.stall_threshold * 1e9)))
        self.render_lead = RenderLead()
        self.events = [tm.EventLog() for _ in self.sim.arms]
        self._pending_scene_stamp = None
        self._after_hand = None  # (events, stamp) of the hand frame whose truth and scene image are still to send
        self._ahead = None  # realtime: (t_ns, messages) of the next hand frame, rendered just before its instant
        self.stop_flag = None  # run's StopFlag: the loops end when it is set, and the final status still goes out
        self.stats = {
            "frames": 0,
            "scene_frames": 0,
            "lockstep_timeouts": 0,
            "lockstep_halts": 0,
            "commands": 0,
            "rejected_commands": 0,
            "late_commands": 0,
            "ack_wait_s": 0.0,
            "compute_s": 0.0,
            "publish_s": 0.0,
        }

        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK_QOS) if self.lockstep else None
        pub = self.create_publisher
        self.pub_hands = [pub(Image, a.HAND_IMAGE, qos.SENSOR_QOS) for a in self.arm_topics]
        self.pub_hand_infos = [pub(CameraInfo, a.HAND_INFO, qos.SENSOR_QOS) for a in self.arm_topics]
        self.pub_hand, self.pub_hand_info = self.pub_hands[0], self.pub_hand_infos[0]
        self.pub_scene = self.create_publisher(Image, topics.SCENE_IMAGE, qos.SENSOR_QOS)
        self.pub_scene_info = self.create_publisher(CameraInfo, topics.SCENE_INFO, qos.SENSOR_QOS)
        self.pub_joints = [pub(JointState, a.JOINT_STATES, qos.SENSOR_QOS) for a in self.arm_topics]
        self.pub_tf = self.create_publisher(TFMessage, topics.TF, qos.TF_QOS)  # odom -> base_link (odometry)
        T = topics.truth_topic
        self.pub_truth = {
            "leaves": self.create_publisher(MarkerArray, T("leaves"), qos.LATCHED_QOS),
            "hand_features": self.create_publisher(MarkerArray, T("hand_features"), qos.TRUTH_QOS),
            "base_pose": self.create_publisher(PoseStamped, T("base_pose"), qos.TRUTH_QOS),
            "base_twist": self.create_publisher(TwistStamped, T("base_twist"), qos.TRUTH_QOS),
            "nozzle": self.create_publisher(PointStamped, T("nozzle"), qos.TRUTH_QOS),
            "nozzle_height": self.create_publisher(Float64, T("nozzle_height"), qos.TRUTH_QOS),
            "spray_spot": self.create_publisher(PointStamped, T("spray_spot"), qos.TRUTH_QOS),
            "spray_target": self.create_publisher(PointStamped, T("spray_target"), qos.TRUTH_QOS),
            "spray_error": self.create_publisher(Vector3Stamped, T("spray_error"), qos.TRUTH_QOS),
            "joint_states": self.create_publisher(JointState, T("joint_states"), qos.TRUTH_QOS),
            "events": self.create_publisher(DiagnosticArray, T("events"), qos.AUDIT_QOS),
        }
        # a further arm's truth (its nozzle, spray, joints, events) under /sim/truth/<arm>/
        self.pub_arm_truth = [self.pub_truth] + [
            {
                **{
                    key: self.create_publisher(
                        self.pub_truth[key].msg_type, topics.arm_truth_topic(a.name, k, key), qos.TRUTH_QOS
                    )
                    for key in tm.ARM_TRUTH
                },
                "events": self.create_publisher(
                    DiagnosticArray, topics.arm_truth_topic(a.name, k, "events"), qos.AUDIT_QOS
                ),
            }
            for k, a in enumerate(self.sim.arms[1:], start=1)
        ]
        # The nozzle first: when a frame's nozzle command and joint command are both waiting, the executor takes
        # them in this order, so the nozzle command is timed by its own frame before the joint command opens the
        # gate to the next one (a 50 ms deadman does not forgive a frame's shift).
        # Realtime: the simulation loop takes the commands itself, right before it integrates (CommandReader),
        # so each acts at its DDS arrival time even when the loop was away; taken by the executor thread they
        # came after the physics had passed their arrival whenever the loop ran late (17 % of them, acting late).
        self._command_reader = None if self.lockstep else CommandReader(self)
        owner = self if self.lockstep else self._command_reader.node
        for k, a in enumerate(self.arm_topics):
            owner.create_subscription(Bool, a.NOZZLE, _with_arm(self._on_nozzle, k), qos.COMMAND_QOS)
            owner.create_subscription(JointState, a.JOINT_VELOCITY_CMD, _with_arm(self._on_command, k), qos.COMMAND_QOS)
        self.raw_acks = RawAckSubscriptions(
            self, lambda: self.gate.topics, self.cmd_topics, self._on_raw_ack, self.ack_diag
        )
        if self.raw_acks.wanted():
            self.raw_acks.resolve()
            self.create_timer(0.2, self.raw_acks.resolve)
        # Realtime: the scene camera (1296x966, the costliest render: 15 ms and more) is rendered and sent by a
        # thread of its own, so it never holds up a hand frame; cv2 releases the GIL, and the second core works.
        self._scene_worker = SceneWorker(self) if not self.lockstep and p.publish_scene_camera else None
        self.outbox = Outbox()  # published when the lockstep gate opens
        self.get_logger().info(
            f"simulator ready: mode {p.mode}, {len(self.sim.leaves)} leaves, seed {p.seed}, "
            f"arms {[a.name or '(root)' for a in self.sim.arms]}, "
            f"ack topics {self.gate.frame_topics or 'none (free-run)'}"
        )

    def running(self) -> bool:
        """The loops go on until a stop is requested (the StopFlag of run) or the context is shut down."""
        return rclpy.ok() and not (self.stop_flag is not None and self.stop_flag.is_set())

    def destroy_node(self):
        if self._command_reader is not None:
            self._command_reader.destroy()
        return super().destroy_node()

    def _stamp(self, t_ns: int):
        return ns_to_stamp(self.timing.stamp_ns(t_ns))

    # ------------------------------------------------------------------------------------- commands
    def _on_command(self, msg: JointState, info, arm: int = 0) -> None:
        """Check and queue a joint velocity command; a rejected one (counted, on /diagnostics) acknowledges nothing."""
        stamp = stamp_to_ns(msg.header.stamp)
        received = (info.get("received_timestamp") if isinstance(info, dict) else None) or time.time_ns()
        sent = info.get("source_timestamp") if isinstance(info, dict) else None
        try:
            v = joint_velocities(msg.name, msg.velocity)
            with self._cond:
                self.stats["late_commands"] += int(self.timing.push(self.sim, v, stamp, received, sent, arm))
                self.stats["commands"] += 1
        except InvalidInputError as exc:
            self.stats["rejected_commands"] += 1
            self.cmd_diag.error(f"rejected joint velocity command: {exc}", rejected=self.stats["rejected_commands"])
            return
        # the ack only for an accepted command, and only after it is queued: the gate must not open before
        self.gate.ack(self.cmd_topics[arm], stamp)

    def _on_nozzle(self, msg: Bool, info, arm: int = 0) -> None:
        """std_msgs/Bool carries no stamp: it acts as `CommandTiming.nozzle_effective_ns` says."""
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        with self._cond:
            self.valves[arm].command(bool(msg.data), self.timing.nozzle_effective_ns(received, self.sim.t_ns))

    # ----------------------------------------------------------------------------------------- acks
    def _on_raw_ack(self, topic: str, stamp_ns: int) -> None:
        self.timing.check_ack_stamp(stamp_ns, self.sim.t_ns)
        self.gate.ack(topic, stamp_ns)

    def _wait_startup(self) -> None:
        """Lockstep: wait until the ack topics have publishers and the hand image a subscriber, and for the
        recorder, the nodes and the links asked for (bounded); free-run (no ack topics) only for the latter: a
        short free-run would otherwise be over before a slow discovery has matched its observers."""
        p = self.p
        needs = startup_needs(
            self.gate.topics,
            p.publish_scene_camera,
            [pub.topic_name for pub in self.pub_truth.values()],
            p.startup_wait_for_recorder,
            p.recorder_node,
            p.startup_wait_for_nodes,
            topics.each_arm_topics(p.startup_wait_for_topics, self.arm_namespaces),
            self.arm_namespaces,
        )
        if not startup_wanted(needs):
            return
        graph = NodeGraph(self, self.raw_acks, self.pub_hands)
        if not wait_until(lambda: startup_ready(needs, graph, self.raw_acks.bad), p.startup_timeout, self.running):
            self.ack_diag.warn("startup: ack publishers or image subscribers still missing; starting anyway")

    def _await(self, stamp_ns: int) -> None:
        t0 = time.monotonic()
        answered = self.gate.wait(stamp_ns, self.p.lockstep_timeout, self.running)
        self.stats["ack_wait_s"] += time.monotonic() - t0
        if answered or not self.running():
            return
        self.stats["lockstep_timeouts"] += 1
        timeout = self.gate.timed_out(stamp_ns)
        self.ack_diag.warn(
            f"lockstep timeout: no ack from {timeout.missing}", lockstep_timeouts=self.stats["lockstep_timeouts"]
        )
        if timeout.recorder_dropped:
            self.ack_diag.warn(
                f"the recorder's progress ({timeout.recorder_dropped}) did not come within the "
                f"lockstep timeout {RECORDER_MISSES} frames in a row: the run goes on without "
                "waiting for it (the bag may miss frames)"
            )
        if timeout.control:
            # The control chain did not answer the frame: it is stalled or dead. The arm must not go on at its
            # last velocity (with the nozzle open) for each second-long wait: stop it and close the nozzle now.
            # Several arms: the arms whose chain did not answer.
            with self._cond:
                t_ns = self.sim.t_ns
                for k, topic in enumerate(self.cmd_topics):
                    if topic in timeout.missing:
                        self.sim.arms[k].dynamics.halt(t_ns)
                        self.valves[k].close_now(t_ns)
                        self.sim.arms[k].nozzle_open = False
            self.stats["lockstep_halts"] += 1
            self.ack_diag.error(
                "lockstep timeout: no joint command for the frame: arm stopped, nozzle closed",
                lockstep_halts=self.stats["lockstep_halts"],
                sim_time=t_ns * 1e-9,
            )

    # ------------------------------------------------------------------------------------ publishing
    def _render_hand_ahead(self, t_ns: int) -> None:
        """The next hand frame, rendered and serialized just before its instant (realtime): at its instant only
        the sending is left (the render and the message's conversion were the largest part of its age)."""
        t0 = time.perf_counter()
        frames = []
        for k in range(len(self.sim.arms)):
            with self._cond:  # the commands queued so far are in the image
                img = self.sim.render_hand_ahead(t_ns, k)
            info, msg = tm.camera_messages(self.sim, "hand", img, self._stamp(t_ns), self.p.hand_encoding, k)
            frames.append((serialize_message(info), serialize_message(msg)))
        self._ahead = (t_ns, frames)
        self.render_lead.record((time.perf_counter() - t0) * 1e3)

    def _publish_camera(self, which: str, stamp) -> None:
        hand = which == "hand"
        ahead = None
        if hand:
            ahead, self._ahead = self._ahead, None
        for k in range(len(self.sim.arms)) if hand else (0,):
            if hand and ahead is not None and ahead[0] == self.sim.t_ns:
                info, msg = ahead[1][k]
            else:
                img = self.sim.render(which, arm=k)
                info, msg = tm.camera_messages(self.sim, which, img, stamp, self.p.hand_encoding, k)
            # camera_info first: a node that needs the intrinsics to use an image then has them when it arrives.
            self.outbox.emit(self.pub_hand_infos[k] if hand else self.pub_scene_info, info)
            self.outbox.emit(self.pub_hands[k] if hand else self.pub_scene, msg)
        self.stats["frames" if hand else "scene_frames"] += 1
        if not hand:
            self._pending_scene_stamp = stamp_to_ns(stamp)

    def publish_leaves(self) -> None:
        self.pub_truth["leaves"].publish(tm.leaf_markers(self.sim.leaves, self._stamp(self.sim.t_ns)))

    def _status(self, level: str, message: str, wall_elapsed: float) -> None:
        with self._cond:
            ages, delays = list(self.timing.command_ages), list(self.timing.receive_delays)
        values = tm.status_values(
            self.p.mode, self.sim, self.stats, self.valves, self.pacer.stats, ages, delays, wall_elapsed
        )
        getattr(self.diag, level)(message, **values)

    def _periodic_status(self, wall0: float) -> None:
        now = time.monotonic()
        if now < self._next_status:
            return
        self._next_status = now + self.p.status_period
        level, message, self._status_seen = tm.running_status(
            self.pacer.stats,
            self._status_seen,
            sum(a.dynamics.stale_commands + a.dynamics.stale_refused for a in self.sim.arms),
        )
        self._status(level, message, now - wall0)
        self.publish_leaves()

    def _build_event(self, t_ns: int, events: list[str], stamp) -> None:
        if self.pub_clock is not None:
            self.outbox.emit(self.pub_clock, Clock(clock=stamp))
        for k, arm in enumerate(self.sim.arms):
            who = self.get_fully_qualified_name() + (f"/{arm.name}" if k else "")
            for t, kind, text, values in self.events[k].new_events(arm.dynamics.events, self.valves[k].changes):
                msg = tm.event_message(t, self._stamp(t), kind, text, values, who)
                self.outbox.emit(self.pub_arm_truth[k]["events"], msg)
        if "joint_state" in events:
            for k, pub in enumerate(self.pub_joints):
                self.outbox.emit(pub, tm.joint_state(*self.sim.joint_state(k), stamp))
            self.outbox.emit(self.pub_tf, tm.odom_transform(self.sim, stamp))
        if "hand" in events:
            # The control chain's input goes first; the truth, the hand-feature markers and the scene camera
            # (the costliest render and message) are built and sent after it (`_send_after_hand`), while the
            # sim state is still this frame's: they used to delay the hand image by 2-10 ms.
            self._publish_camera("hand", stamp)
            self._after_hand = (events, stamp)
            return
        self._build_rest(events, stamp)

    def _build_rest(self, events: list[str], stamp) -> None:
        if "truth" in events:
            for k in range(len(self.sim.arms)):
                for key, msg in tm.truth_messages(self.sim, stamp, k):
                    self.outbox.emit(self.pub_arm_truth[k][key], msg)
        if "hand" in events:
            markers = tm.hand_feature_markers(self.sim.hand_features_truth(), stamp)  # the first arm's camera
            self.outbox.emit(self.pub_truth["hand_features"], markers)
        if "scene" in events and self.sim.config.publish_scene_camera:
            if self._scene_worker is not None:  # realtime: rendered beside the loop (the hand camera first)
                if not self._scene_worker.submit(self.sim.t, stamp):
                    self.pacer.stats.dropped["scene"] += 1  # the last one is still being rendered: dropped
            else:
                self._publish_camera("scene", stamp)

    def _send_after_hand(self) -> None:
        """Build and publish what `_build_event` held back from the hand frame just published."""
        if self._after_hand is None:
            return
        events, stamp = self._after_hand
        self._after_hand = None
        t0 = time.monotonic()
        self._build_rest(events, stamp)
        t1 = time.monotonic()
        self.outbox.flush()
        self.stats["compute_s"] += t1 - t0
        self.stats["publish_s"] += time.monotonic() - t1

    # ------------------------------------------------------------------------------------------ loop
    def _advance(self) -> tuple[int, list[str], bool]:
        """Integrate to the next event, the valve following: (sim time, events, the valve's deadman closed it)."""
        with self._cond:
            t_ns, events = self.sim.advance()
            closures = sum(v.deadman_closures for v in self.valves)
            for arm, valve in zip(self.sim.arms, self.valves, strict=True):
                arm.nozzle_open = valve.update(t_ns)
        return t_ns, events, sum(v.deadman_closures for v in self.valves) > closures

    def _deadman_closed(self, t_ns: int) -> None:
        self.cmd_diag.error(
            "nozzle closed by its deadman: no nozzle command for "
            f"{self.p.nozzle_timeout:.3f} s{' of sim time' if self.lockstep else ''}",
            sim_time=t_ns * 1e-9,
            deadman_closures=sum(v.deadman_closures for v in self.valves),
        )

    def run(self, stop=None) -> str:
        """The simulation loop (call from the main thread while an executor spins the node elsewhere) until the
        run is over or `stop` (a StopFlag) is set; returns how it ended."""
        self.stop_flag = stop
        self.publish_leaves()
        if self.lockstep:
            self._wait_startup()
        self.timing.wall_start_ns = time.time_ns()
        wall0 = time.monotonic()
        self._next_status = wall0 + self.p.status_period
        self._status_seen = {"stalls": 0, "dropped": 0, "stale": 0}
        reason = (self._run_lockstep if self.lockstep else self._run_realtime)(wall0)
        if self._scene_worker is not None:
            self._scene_worker.stop()
        if rclpy.ok():  # the last status: how the run ended, and its figures
            if reason:
                self._status("ok", f"finished: {reason}", time.monotonic() - wall0)
            else:
                self._status("warn", "stopped before the end of the row (stop requested)", time.monotonic() - wall0)
        reason = reason or "stopped"
        self.get_logger().info(
            f"simulation finished at t = {self.sim.t:.3f} s: {reason}; {self.stats['frames']} hand frames, "
            f"{self.stats['lockstep_timeouts']} lockstep timeouts, {self.pacer.stats.dropped['hand']} hand frames "
            f"dropped, {self.pacer.stats.stalls} stalls, RTF {self.sim.t / max(time.monotonic() - wall0, 1e-9):.2f}"
        )
        return reason

    def _run_lockstep(self, wall0: float) -> str | None:
        """Lockstep: the next frame is computed while the graph answers the last one (`lockstep.run_pipelined`)."""

        def compute():
            t0 = time.monotonic()
            out = self._compute()
            self.stats["compute_s"] += time.monotonic() - t0
            return out

        def publish(t_ns: int, hand_stamp: int | None):
            t0 = time.monotonic()
            with self._cond:  # before the frame goes out: its answer may come back at once
                self.timing.awaiting_stamp = hand_stamp
                self.timing.published_ns = t_ns
            self.outbox.flush()
            self.stats["publish_s"] += time.monotonic() - t0

        def after():
            self._send_after_hand()
            if self._pending_scene_stamp is not None:
                self.gate.require_scene(self._pending_scene_stamp)
                self._pending_scene_stamp = None
            self._periodic_status(wall0)

        return run_pipelined(self.running, self.sim.finished, compute, self._await, publish, after)

    def _compute(self) -> tuple[int, int | None]:
        """Advance and build the messages of the next event; in acknowledged lockstep, of every event up to
        and including the next hand frame. Returns (sim time, stamp of that hand frame or None)."""
        while True:
            t_ns, events, closed = self._advance()
            if closed:
                self._deadman_closed(t_ns)
            stamp = self._stamp(t_ns)
            self._build_event(t_ns, events, stamp)
            if not self.gate.frame_topics:
                return t_ns, None
            if "hand" in events:
                return t_ns, stamp_to_ns(stamp)
            if self.sim.finished():
                return t_ns, None

    def _run_realtime(self, wall0: float) -> str | None:
        """Realtime: sleep until the next event is due, then integrate to it and produce what is still worth
        producing (`pacing.RealtimePacer`); when the loop comes back late it catches up event by event."""
        sim = self.sim
        reason = sim.finished()
        while self.running() and not reason:
            self._command_reader.take_all()  # first: what arrived acts at its arrival time, the hand frame sees it
            hand_ns = sim.next_time("hand")
            action, sleep_s = next_action(
                self.timing.now_sim_ns(sim.t_ns),
                sim.next_event_ns(),
                hand_ns,
                self.render_lead.lead_ns,
                self._ahead is None and sim.config.render_hand,
            )
            if action == "ahead":
                self._render_hand_ahead(hand_ns)
                continue
            if action == "sleep":  # until the next event, or until the next hand frame is to be rendered
                time.sleep(sleep_s)
                continue
            t0 = time.monotonic()
            t_ns, events, closed = self._advance()  # the commands that arrived meanwhile act at their arrival times
            reason = sim.finished()
            kept, dropped = self.pacer.select(t_ns, events, self.timing.now_sim_ns(sim.t_ns), sim.next_times())
            if closed:
                self._deadman_closed(t_ns)
            if dropped and ("hand" in dropped or "scene" in dropped):
                self.pacing_diag.warn(
                    "camera frames dropped: the simulator is behind the wall clock",
                    hand_dropped=self.pacer.stats.dropped["hand"],
                    scene_dropped=self.pacer.stats.dropped["scene"],
                    behind_ms=(self.timing.now_sim_ns(sim.t_ns) - t_ns) * 1e-6,
                )
            for stall in self.pacer.pop_finished_stalls():
                self.pacing_diag.error(
                    f"simulator stalled: {stall.behind_ns * 1e-6:.0f} ms behind the wall clock at sim time "
                    f"{stall.start_ns * 1e-9:.3f} s ({stall.hand_dropped} hand, {stall.scene_dropped} scene frames "
                    "dropped)",
                    stalls=self.pacer.stats.stalls,
                    behind_ms=stall.behind_ns * 1e-6,
                )
            self._build_event(t_ns, kept, self._stamp(t_ns))
            self.stats["compute_s"] += time.monotonic() - t0
            t0 = time.monotonic()
            with self._cond:
                self.timing.published_ns = t_ns
            self.outbox.flush()
            self.stats["publish_s"] += time.monotonic() - t0
            self._send_after_hand()
            self._periodic_status(wall0)
        return reason


def main(args=None) -> int:
    return run_node(SimulatorNode, args, name="simulator", config=SimulatorConfig)


if __name__ == "__main__":
    sys.exit(main())
