"""The simulator node (console script `simulator`): a thin ROS shell over `spray_sim.simulation.Simulation`.

Publishes both cameras (image_raw + camera_info), /joint_states, /clock (lockstep) and the ground truth under
/sim/truth/ (see the package README); subscribes /arm/joint_velocity_cmd and /spray/nozzle.

Modes (parameter `mode`):
* `lockstep`: the node publishes /clock (its own clock stays the wall clock: use_sim_time is not used) and,
  after each eye-in-hand frame, waits until every topic of `lockstep_ack_topics` has carried a message whose
  header.stamp >= that frame's stamp, or `lockstep_timeout` wall seconds (counted, on /diagnostics). With
  `lockstep_ack_topics: [""]` (or []) it free-runs as fast as it can.
  Acks on the joint command topic are read from the commands themselves; any other ack topic is subscribed raw
  once its type is known from the graph (get_topic_names_and_types), and the stamp is read from the CDR bytes
  (4-byte encapsulation header, then int32 sec, uint32 nanosec): only types whose first field is a
  std_msgs/Header are valid acks (others are reported on /diagnostics and ignored).
  Nothing stamped after a frame is published before that frame is answered; but since a command answering
  the frame stamped t acts at t + frame period + command_latency, the next frame is already computed
  (rendered) while the graph answers, which keeps both cores busy.
* `realtime`: sim time follows the wall clock; stamps are wall time (ROS time); commands act on arrival (their
  DDS reception time). The world does not wait (`pacing.py`): each time the loop runs it integrates the physics up
  to the wall clock's present, a camera frame or joint state whose successor is already due is dropped (counted),
  and every episode of running more than `stall_threshold` behind is a stall, reported at ERROR.

Commands are checked before they act or acknowledge anything: 4 finite velocities of the arm's joints, and a stamp
that is no later than the newest published frame (lockstep) or the wall clock plus `future_stamp_tolerance`
(realtime); a rejected command acknowledges no frame. When a frame's joint command does not come within
`lockstep_timeout`, the simulator stops the arm and closes the nozzle at once (the chain is stalled or dead), and
goes on waiting frame by frame. Watchdogs of their own stop the arm (`command_timeout`) and close the nozzle
(`nozzle_timeout`) when their commands stop, 50 ms each. What the arm and the valve did (watchdog stops, halts,
coming to rest, nozzle openings and closings with the cause) is published on /sim/truth/events, one
DiagnosticArray per event stamped with its sim time, for tests and the audit.

The node exits 0 after a final /diagnostics status when the platform has passed the last leaf (+ end_margin)
or `max_sim_time` is reached.
"""

from __future__ import annotations

import importlib
import math
import queue
import struct
import sys
import threading
import time
from collections import deque

import cv2
import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool, Float64
from visualization_msgs.msg import Marker, MarkerArray

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.config import to_values
from spray_core.errors import InvalidInputError
from spray_core.ros import qos, topics
from spray_core.ros.conversions import array_to_image, camera_to_camera_info, ns_to_stamp, stamp_to_ns
from spray_core.ros.diagnostics import DiagnosticsReporter
from spray_core.ros.node import StopFlag
from spray_core.ros.params import ParameterError, Params, check_unknown_parameters, declare_config

from .config import SimulatorConfig
from .nozzle import NozzleValve
from .pacing import RealtimePacer
from .simulation import Simulation

_HEADER_TYPES = ("std_msgs/Header", "std_msgs/msg/Header")
RECORDER_MISSES = 3  # lockstep timeouts in a row after which a silent recorder is waited for no more


def cdr_header_stamp_ns(data: bytes) -> int:
    """Stamp (ns) of a serialized message whose first field is a std_msgs/Header: CDR encapsulation (4 bytes:
    0x00 0x00 big endian, 0x00 0x01 little endian), then int32 sec, uint32 nanosec."""
    if len(data) < 12:
        raise InvalidInputError(f"CDR message too short for a header: {len(data)} bytes")
    fmt = "<iI" if data[1] & 0x01 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def _import_message(type_name: str):
    """'pkg/msg/Type' -> the Python message class."""
    parts = type_name.split("/")
    if len(parts) != 3:
        raise InvalidInputError(f"cannot import message type {type_name!r}")
    return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])


def _quaternion(R: np.ndarray):
    """(x, y, z, w) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0, R[1, 0] - R[0, 1])
    return x, y, z, w


def _set_pose(pose, T: np.ndarray) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    o = pose.orientation
    o.x, o.y, o.z, o.w = _quaternion(T[:3, :3])


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("simulator", **kwargs)
        self.config = declare_config(self, SimulatorConfig)
        self.p = Params(to_values(self.config))  # the same values by parameter name
        self.diag = DiagnosticsReporter(self, "simulator")
        self.cmd_diag = DiagnosticsReporter(self, "commands", publisher=self.diag.publisher)
        self.ack_diag = DiagnosticsReporter(self, "lockstep", publisher=self.diag.publisher)
        check_unknown_parameters(self, self.p.names(), diagnostics=self.diag)
        p = self.p
        cv2.setNumThreads(int(p.opencv_threads))
        self.sim = Simulation(self.config.scenario(), self.config.sim)
        self.lockstep = p.mode == "lockstep"
        # a YAML [] arrives as an unset value (rclpy cannot type an empty list): free-run, like [""]
        self.ack_topics = [t for t in (p.lockstep_ack_topics or []) if t] if self.lockstep else []
        self._recorder_ack = (p.recorder_progress_topic if self.lockstep and self.ack_topics
                              and p.lockstep_wait_for_recorder and p.recorder_progress_topic else "")
        if self._recorder_ack and self._recorder_ack not in self.ack_topics:
            self.ack_topics.append(self._recorder_ack)
        self._recorder_misses = 0  # consecutive frames the recorder's progress did not come for
        # Scene frames are acknowledged too (by the scene localizer's crops, stamped with the scene image), so a
        # slow localizer is waited for instead of dropping frames: the run stays deterministic under load.
        self.scene_ack_topics = ([t for t in (p.lockstep_scene_ack_topics or []) if t]
                                 if self.lockstep and self.ack_topics and p.publish_scene_camera else [])
        self._scene_required = -1  # stamp of the last published scene frame
        self._pending_scene_stamp = None
        self._after_hand = None  # (events, stamp) of the hand frame whose truth and scene image are still to send
        self._cond = threading.Condition()
        self._acks: dict[str, int] = dict.fromkeys(self.ack_topics + self.scene_ack_topics, -1)
        self._ack_subs: dict[str, object] = {}
        self._bad_ack_types: set[str] = set()
        self._wall_start_ns = time.time_ns()
        self.valve = NozzleValve(p.nozzle_timeout)  # the nozzle, with its own deadman
        self._awaiting_stamp = None  # stamp of the hand frame the graph is answering (lockstep)
        self.stop_flag = None  # main's StopFlag: the loops end when it is set, and the final status still goes out
        self._ahead = None  # realtime: (t_ns, messages) of the next hand frame, rendered just before its instant
        self._ahead_ms: deque = deque(maxlen=60)  # how long the last of those renders took, ms
        self._ahead_lead_ns = 8_000_000  # how long before its instant the next one is rendered
        self._published_ns = -1  # sim time of the newest event published: no valid stamp lies beyond it
        self.pacer = RealtimePacer(int(round(p.stall_threshold * 1e9)))
        self.pacing_diag = DiagnosticsReporter(self, "realtime", publisher=self.diag.publisher)
        # realtime: s from each frame's stamp (exposure) to the arrival of the first command answering it
        self._command_ages: list[float] = []
        self._receive_delays: list[float] = []  # s from a command's DDS source timestamp to its reception
        self._newest_answered = -1
        self._events_sent = {"arm": 0, "valve": 0}
        self.stats = {"frames": 0, "scene_frames": 0, "lockstep_timeouts": 0, "lockstep_halts": 0, "commands": 0,
                      "rejected_commands": 0, "late_commands": 0, "ack_wait_s": 0.0,
                      "compute_s": 0.0, "publish_s": 0.0}

        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK_QOS) if self.lockstep else None
        self.pub_hand = self.create_publisher(Image, topics.HAND_IMAGE, qos.SENSOR_QOS)
        self.pub_hand_info = self.create_publisher(CameraInfo, topics.HAND_INFO, qos.SENSOR_QOS)
        self.pub_scene = self.create_publisher(Image, topics.SCENE_IMAGE, qos.SENSOR_QOS)
        self.pub_scene_info = self.create_publisher(CameraInfo, topics.SCENE_INFO, qos.SENSOR_QOS)
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, qos.SENSOR_QOS)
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
        # The nozzle first: when a frame's nozzle command and joint command are both waiting, the executor takes
        # them in this order, so the nozzle command is timed by its own frame before the joint command opens the
        # gate to the next one (a 50 ms deadman does not forgive a frame's shift).
        # Realtime: the simulation loop takes the commands itself, right before it integrates (CommandReader),
        # so each acts at its DDS arrival time even when the loop was away; taken by the executor thread they
        # came after the physics had passed their arrival whenever the loop ran late (17 % of them, acting late).
        self._command_reader = None if self.lockstep else CommandReader(self)
        owner = self if self.lockstep else self._command_reader.node
        owner.create_subscription(Bool, topics.NOZZLE, self._on_nozzle, qos.COMMAND_QOS)
        owner.create_subscription(JointState, topics.JOINT_VELOCITY_CMD, self._on_command, qos.COMMAND_QOS)
        if any(t != topics.JOINT_VELOCITY_CMD for t in self.ack_topics + self.scene_ack_topics):
            self._resolve_ack_topics()
            self.create_timer(0.2, self._resolve_ack_topics)
        # Realtime: the scene camera (1296x966, the costliest render: 15 ms and more) is rendered and sent by a
        # thread of its own, so it never holds up a hand frame; cv2 releases the GIL, and the second core works.
        self._scene_worker = (SceneWorker(self) if not self.lockstep and p.publish_scene_camera else None)
        self._out: list = []  # (publisher, message) computed ahead, published when the lockstep gate opens
        self._publish_queue: queue.Queue = queue.Queue(maxsize=4)  # bounded: free-run cannot run away
        self._publisher_thread = None
        if p.publish_thread:
            self._publisher_thread = threading.Thread(target=self._publish_worker, daemon=True)
            self._publisher_thread.start()
        self.get_logger().info(
            f"simulator ready: mode {p.mode}, {len(self.sim.leaves)} leaves, seed {p.seed}, "
            f"ack topics {self.ack_topics or 'none (free-run)'}"
        )

    def running(self) -> bool:
        """The loops go on until a stop is requested (the StopFlag of main) or the context is shut down."""
        return rclpy.ok() and not (self.stop_flag is not None and self.stop_flag.is_set())

    # ------------------------------------------------------------------------------------------ time
    def stamp_ns(self, t_ns: int) -> int:
        """Message stamp of sim time t_ns: sim time itself in lockstep, wall time in realtime."""
        return t_ns if self.lockstep else self._wall_start_ns + t_ns

    def _sim_ns_of_stamp(self, stamp_ns: int) -> int:
        return stamp_ns if self.lockstep else stamp_ns - self._wall_start_ns

    def _now_sim_ns(self) -> int:
        return self.sim.t_ns if self.lockstep else time.time_ns() - self._wall_start_ns

    # ------------------------------------------------------------------------------------- commands
    def _reject(self, why: str) -> None:
        self.stats["rejected_commands"] += 1
        self.cmd_diag.error(f"rejected joint velocity command: {why}",
                            rejected=self.stats["rejected_commands"])

    def _on_command(self, msg: JointState, info) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        sent = info.get("source_timestamp") if isinstance(info, dict) else None
        # the ack only for an accepted command, and only after it is queued: the gate must not open before
        if self._apply_command(msg, stamp, received or time.time_ns(), sent):
            self._ack(topics.JOINT_VELOCITY_CMD, stamp)

    def _stamp_bound_ns(self) -> int:
        """Latest sim time a stamp may name: the newest published event (lockstep), the wall clock's present
        plus the tolerance (realtime)."""
        if self.lockstep:
            return self._published_ns
        return self._now_sim_ns() + int(round(self.p.future_stamp_tolerance * 1e9))

    def _apply_command(self, msg: JointState, stamp: int, received_wall_ns: int,
                       sent_wall_ns: int | None = None) -> bool:
        """Check and queue a joint velocity command; False (counted, on /diagnostics) when rejected."""
        names, vel = list(msg.name), list(msg.velocity)
        if len(vel) != len(ACTIVE_JOINTS) or len(names) != len(ACTIVE_JOINTS):
            self._reject(f"need {len(ACTIVE_JOINTS)} names and velocities {list(ACTIVE_JOINTS)}, "
                         f"got {len(names)} names and {len(vel)} velocities")
            return False
        if sorted(names) != sorted(ACTIVE_JOINTS):
            self._reject(f"joint names {names} are not {list(ACTIVE_JOINTS)}")
            return False
        v = np.array([vel[names.index(j)] for j in ACTIVE_JOINTS], float)
        if not np.all(np.isfinite(v)):
            self._reject(f"non-finite velocities {v.tolist()}")
            return False
        stamp_sim = self._sim_ns_of_stamp(stamp)
        with self._cond:
            bound = self._stamp_bound_ns()
            if stamp_sim > bound:
                self._reject(f"stamp {stamp * 1e-9:.3f} s lies in the future (latest valid "
                             f"{self.stamp_ns(max(bound, 0)) * 1e-9:.3f} s): it answers no frame published")
                return False
            if self.lockstep:
                eff = self.sim.push_command(stamp_sim, v)
                if eff < self.sim.t_ns:
                    self.stats["late_commands"] += 1
            else:
                arrival = self._sim_ns_of_stamp(received_wall_ns)
                if arrival < self.sim.t_ns:  # the physics already passed its arrival: it acts now, late
                    self.stats["late_commands"] += 1
                # judged by when it was sent, acting when it arrives (ArmDynamics); how long the simulator took to
                # receive it is its own delay, kept apart
                sent_sim = None if not sent_wall_ns else self._sim_ns_of_stamp(min(sent_wall_ns, received_wall_ns))
                if sent_sim is not None:
                    self._receive_delays.append((received_wall_ns - sent_wall_ns) * 1e-9)
                    if len(self._receive_delays) > 20000:
                        del self._receive_delays[:10000]
                self.sim.push_command(stamp_sim, v, effective_ns=max(arrival, self.sim.t_ns), sent_ns=sent_sim)
                if stamp > self._newest_answered:  # the first command answering a frame: the end-to-end latency
                    self._newest_answered = stamp
                    self._command_ages.append((received_wall_ns - stamp) * 1e-9)
                    if len(self._command_ages) > 20000:
                        del self._command_ages[:10000]
            self.stats["commands"] += 1
        return True

    def _on_nozzle(self, msg: Bool, info) -> None:
        """std_msgs/Bool carries no stamp: in lockstep it answers the frame being awaited, and acts with the same
        latency as that frame's joint command (frame period + command_latency); in realtime, on arrival (its DDS
        reception time, or the next update when the physics already passed it)."""
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        with self._cond:
            if self.lockstep and self._awaiting_stamp is not None:
                effective = (self._sim_ns_of_stamp(self._awaiting_stamp) + self.sim.hand_period_ns
                             + int(round(self.sim.config.command_latency * 1e9)))
            elif not self.lockstep and received:
                effective = max(self._sim_ns_of_stamp(received), self.sim.t_ns)
            else:
                effective = -1
            self.valve.command(bool(msg.data), effective)

    # ----------------------------------------------------------------------------------------- acks
    def _ack(self, topic: str, stamp_ns: int) -> None:
        if topic not in self._acks:
            return
        with self._cond:
            if stamp_ns > self._acks[topic]:
                self._acks[topic] = stamp_ns
            self._cond.notify_all()

    def _resolve_ack_topics(self) -> None:
        pending = [t for t in self.ack_topics + self.scene_ack_topics
                   if t != topics.JOINT_VELOCITY_CMD and t not in self._ack_subs]
        if not pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in pending:
            types = graph.get(topic)
            if not types or topic in self._bad_ack_types:
                continue
            try:
                cls = _import_message(types[0])
                fields = list(cls.get_fields_and_field_types().items())
                if not fields or fields[0][1] not in _HEADER_TYPES:
                    raise InvalidInputError(f"type {types[0]} does not start with a std_msgs/Header")
            except (InvalidInputError, ImportError, AttributeError) as exc:
                self._bad_ack_types.add(topic)
                self.ack_diag.error(f"ack topic {topic} cannot acknowledge frames: {exc}")
                continue
            infos = self.get_publishers_info_by_topic(topic)
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            profile = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                                 else ReliabilityPolicy.RELIABLE)
            self._ack_subs[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self._on_raw_ack(t, data), profile, raw=True)
            self.get_logger().info(f"lockstep: acks from {topic} ({types[0]}, raw CDR header stamp)")

    def _on_raw_ack(self, topic: str, data: bytes) -> None:
        try:
            stamp = cdr_header_stamp_ns(bytes(data))
            if self._sim_ns_of_stamp(stamp) > self._stamp_bound_ns():
                raise InvalidInputError(f"stamp {stamp * 1e-9:.3f} s lies in the future: it answers no frame")
            self._ack(topic, stamp)
        except InvalidInputError as exc:
            self.ack_diag.error(f"bad ack on {topic}: {exc}")

    def _wait_acks(self, stamp_ns: int) -> bool:
        """Block until every ack topic answered stamp_ns; False on timeout."""
        deadline = time.monotonic() + self.p.lockstep_timeout
        with self._cond:
            while self.running():
                if (all(self._acks[t] >= stamp_ns for t in self.ack_topics)
                        and all(self._acks[t] >= self._scene_required for t in self.scene_ack_topics)):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return False

    def _wait_startup(self) -> None:
        """Lockstep: wait until the ack topics have publishers and the hand image a subscriber (bounded)."""
        if not self.ack_topics:
            return
        deadline = time.monotonic() + self.p.startup_timeout
        recorded = [topics.CLOCK, topics.HAND_IMAGE, topics.HAND_INFO, topics.JOINT_STATES]
        if self.p.publish_scene_camera:
            recorded += [topics.SCENE_IMAGE, topics.SCENE_INFO]
        observers = [n for n in (self.p.startup_wait_for_nodes or []) if n]
        links = [t for t in (self.p.startup_wait_for_topics or []) if t]
        watched = recorded + [pub.topic_name for pub in self.pub_truth.values()]
        while self.running() and time.monotonic() < deadline:
            acks = self.ack_topics + self.scene_ack_topics
            ready = all(self.count_publishers(t) > 0 for t in acks)
            if self.p.startup_wait_for_recorder:
                # A recording must hold the whole run: its first frame included.
                ready = ready and all(
                    any(i.node_name == self.p.recorder_node for i in self.get_subscriptions_info_by_topic(t))
                    for t in recorded)
            # Observers such as the evaluator: one of their subscriptions seen, the rest of their endpoints are
            # announced with it (a loaded machine once had the evaluator match 1.8 s into the run).
            subscribers = {i.node_name for t in watched for i in self.get_subscriptions_info_by_topic(t)}
            ready = ready and all(name in subscribers for name in observers)
            ready = ready and all(self.count_publishers(t) > 0 and self.count_subscribers(t) > 0 for t in links)
            # raw ack subscriptions: created once the type is known from the graph, then matched
            bad = self._bad_ack_types
            raw = [t for t in acks if t != topics.JOINT_VELOCITY_CMD and t not in bad]
            ready = ready and all(t in self._ack_subs and self._ack_subs[t].get_publisher_count() > 0
                                  for t in raw)
            if ready and self.pub_hand.get_subscription_count() > 0:
                time.sleep(0.2)  # let the matching finish both ways
                return
            time.sleep(0.05)
        self.ack_diag.warn("startup: ack publishers or image subscribers still missing; starting anyway")

    # ------------------------------------------------------------------------------------ publishing
    def _publish_joint_states(self, stamp) -> None:
        names, q, qd = self.sim.joint_state()
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(names)
        msg.position = [float(v) for v in q]
        msg.velocity = [float(v) for v in qd]
        self._emit(self.pub_joints, msg)

    def _camera_messages(self, which: str, img, stamp, serialized: bool = False):
        """(camera_info, image) messages of a frame; `serialized`: as CDR bytes (what publish sends anyway)."""
        frame = topics.HAND_CAMERA_OPTICAL if which == "hand" else topics.SCENE_CAMERA_OPTICAL
        msg = array_to_image(img, "rgb8", stamp=stamp, frame_id=frame)
        cam = self.sim.scenario.hand.camera if which == "hand" else self.sim.scenario.scene.camera
        info = camera_to_camera_info(cam, stamp=stamp, frame_id=frame)
        return (serialize_message(info), serialize_message(msg)) if serialized else (info, msg)

    def _render_hand_ahead(self, t_ns: int) -> None:
        """The next hand frame, rendered and serialized just before its instant (realtime): at its instant only
        the sending is left (the render and the message's conversion were the largest part of its age)."""
        t0 = time.perf_counter()
        with self._cond:  # the commands queued so far are in the image
            img = self.sim.render_hand_ahead(t_ns)
        self._ahead = (t_ns, self._camera_messages("hand", img, ns_to_stamp(self.stamp_ns(t_ns)), serialized=True))
        self._ahead_ms.append((time.perf_counter() - t0) * 1e3)
        # The next hand frame is rendered as long before its instant as 9 in 10 of the recent renders took, and
        # 1 ms, so that it leaves at its stamp: the render and the message's conversion were most of its age.
        if len(self._ahead_ms) >= 5:
            lead_ms = float(np.percentile(self._ahead_ms, 90)) + 1.0
            self._ahead_lead_ns = int(min(15.0, max(2.0, lead_ms)) * 1e6)

    def _publish_camera(self, which: str, stamp) -> None:
        ahead, self._ahead = self._ahead, None
        if which == "hand" and ahead is not None and ahead[0] == self.sim.t_ns:
            info, msg = ahead[1]
        else:
            info, msg = self._camera_messages(which, self.sim.render(which), stamp)
        # camera_info first: a node that needs the intrinsics to use an image then has them when it arrives.
        if which == "hand":
            self._emit(self.pub_hand_info, info)
            self._emit(self.pub_hand, msg)
            self.stats["frames"] += 1
        else:
            self._emit(self.pub_scene_info, info)
            self._emit(self.pub_scene, msg)
            self._pending_scene_stamp = stamp_to_ns(stamp)
            self.stats["scene_frames"] += 1

    def _publish_hand_features(self, stamp) -> None:
        arr = MarkerArray()
        clear = Marker(action=Marker.DELETEALL, ns="hand_features")
        clear.header.stamp = stamp
        clear.header.frame_id = topics.HAND_CAMERA_OPTICAL
        arr.markers.append(clear)
        for f in self.sim.hand_features_truth():
            m = Marker(ns="hand_features", id=int(f.leaf_id), type=Marker.SPHERE, action=Marker.ADD)
            m.header = clear.header
            m.pose.position = Point(x=f.features.xg, y=f.features.yg, z=f.features.size)
            m.pose.orientation.z = math.sin(f.features.orientation / 2.0)
            m.pose.orientation.w = math.cos(f.features.orientation / 2.0)
            m.scale.x, m.scale.y = float(f.features.area), float(f.depth)
            m.scale.z = 1.0 if f.fully_visible else 0.0
            m.text = f"leaf {f.leaf_id}"
            arr.markers.append(m)
        self._emit(self.pub_truth["hand_features"], arr)

    def _publish_truth(self, stamp) -> None:
        sim = self.sim
        odom = topics.ODOM
        T_base = sim.world_from_base()
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, odom
        _set_pose(pose.pose, T_base)
        self._emit(self.pub_truth["base_pose"], pose)
        lin, ang = sim.platform_twist()
        tw = TwistStamped()
        tw.header.stamp, tw.header.frame_id = stamp, topics.BASE_LINK
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(v) for v in lin)
        tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = (float(v) for v in ang)
        self._emit(self.pub_truth["base_twist"], tw)
        spray = sim.spray()
        target = sim.leaves[spray.leaf_id].leaf.position
        for key, p in (("nozzle", spray.nozzle_position), ("spray_target", target)):
            msg = PointStamped(point=_point(p))
            msg.header.stamp, msg.header.frame_id = stamp, odom
            self._emit(self.pub_truth[key], msg)
        self._emit(self.pub_truth["nozzle_height"], Float64(data=float(spray.nozzle_height)))
        if spray.valid:
            msg = PointStamped(point=_point(spray.spot))
            msg.header.stamp, msg.header.frame_id = stamp, odom
            self._emit(self.pub_truth["spray_spot"], msg)
        err = Vector3Stamped()
        err.header.stamp, err.header.frame_id = stamp, odom
        err.vector.x = float(spray.distance)
        err.vector.y = float(spray.relative_distance)
        err.vector.z = float(spray.relative_height_error)
        self._emit(self.pub_truth["spray_error"], err)
        js = JointState()
        js.header.stamp = stamp
        js.name = list(ACTIVE_JOINTS)
        js.position = [float(v) for v in sim.arm.q]
        js.velocity = [float(v) for v in sim.arm.qd]
        self._emit(self.pub_truth["joint_states"], js)

    def _build_arm_events(self) -> None:
        """/sim/truth/events: what the arm and the valve did since the last call, one message per event."""
        arm_events = self.sim.arm.events[self._events_sent["arm"]:]
        valve_changes = self.valve.changes[self._events_sent["valve"]:]
        self._events_sent["arm"] = len(self.sim.arm.events)
        self._events_sent["valve"] = len(self.valve.changes)
        names = {"watchdog": "arm stopped by its watchdog (no command for command_timeout)",
                 "halt": "arm halted by the simulator (lockstep timeout)", "rest": "arm at rest"}
        items = [(t, f"arm_{kind}", names[kind], {}) for kind, t in arm_events]
        # a closing says when the last command that kept the valve open took effect (the fault figures' start)
        items += [(t, "nozzle_open" if is_open else "nozzle_closed",
                   f"nozzle {'opened' if is_open else 'closed'} ({why})",
                   {"cause": why, "last_command_s": "" if last is None else f"{last * 1e-9:.6f}"})
                  for t, is_open, why, last in valve_changes]
        for t, kind, text, values in sorted(items, key=lambda item: item[0]):
            self._emit(self.pub_truth["events"], self._event_message(t, kind, text, values))

    def _event_message(self, t_ns: int, kind: str, text: str, values: dict) -> DiagnosticArray:
        msg = DiagnosticArray()
        msg.header.stamp = ns_to_stamp(self.stamp_ns(t_ns))
        msg.header.frame_id = kind
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=f"simulator: {kind}", message=text,
                                  hardware_id=self.get_fully_qualified_name())
        status.values = [KeyValue(key="sim_time", value=f"{t_ns * 1e-9:.6f}")]
        status.values += [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        msg.status = [status]
        return msg

    def publish_leaves(self) -> None:
        arr = MarkerArray()
        stamp = ns_to_stamp(self.stamp_ns(self.sim.t_ns))
        for lf in self.sim.leaves:
            m = Marker(ns="leaves", id=lf.leaf_id, type=Marker.CYLINDER, action=Marker.ADD)
            m.header.stamp, m.header.frame_id = stamp, topics.ODOM
            _set_pose(m.pose, lf.leaf.pose)
            m.scale.x = m.scale.y = float(lf.diameter)
            m.scale.z = 0.001
            m.color.g, m.color.a = 0.8, 1.0
            m.text = (f"id={lf.leaf_id} d={lf.diameter:.5f} h1={lf.canopy_height:.5f} "
                      f"h={lf.desired_nozzle_height:.5f}")
            arr.markers.append(m)
            o = Marker(ns="leaf_outlines", id=lf.leaf_id, type=Marker.LINE_STRIP, action=Marker.ADD)
            o.header = m.header
            o.pose.orientation.w = 1.0
            o.scale.x = 0.001
            o.color.g, o.color.a = 1.0, 1.0
            poly = lf.leaf.world_polygon()
            o.points = [_point(v) for v in np.vstack([poly, poly[:1]])]
            arr.markers.append(o)
        self.pub_truth["leaves"].publish(arr)

    def _command_age_ms(self, percentile: float, ages: list | None = None) -> float:
        """Realtime: the stamp -> arrival age of the recent commands (image exposure -> joint command), ms; or the
        percentile of another such list (s)."""
        with self._cond:
            ages = list(self._command_ages if ages is None else ages)
        return float(np.percentile(ages, percentile) * 1e3) if ages else float("nan")

    def _status(self, level: str, message: str, wall_elapsed: float) -> None:
        sim = self.sim
        rtf = sim.t / wall_elapsed if wall_elapsed > 0 else float("nan")
        values = dict(
            mode=self.p.mode, sim_time=sim.t, real_time_factor=rtf, hand_frames=self.stats["frames"],
            scene_frames=self.stats["scene_frames"], lockstep_timeouts=self.stats["lockstep_timeouts"],
            commands=self.stats["commands"], rejected_commands=self.stats["rejected_commands"],
            late_commands=self.stats["late_commands"], arm_watchdog_stops=sim.arm.timeouts,
            nozzle_deadman_closures=self.valve.deadman_closures,
            joint_limit_hits=sim.arm.limit_hits, render_ms_hand=sim.render_cost_ms("hand"),
            render_ms_scene=sim.render_cost_ms("scene"),
            platform_x=float(sim.platform.profile.distance(sim.t)),
            lockstep_halts=self.stats["lockstep_halts"], stale_commands=sim.arm.stale_commands,
            stale_command_age_ms_max=max(sim.arm.stale_ages, default=0.0) * 1e3,
            stale_command_ages_ms=" ".join(f"{a * 1e3:.0f}" for a in sim.arm.stale_ages[:20]),
            hand_frames_dropped=self.pacer.stats.dropped["hand"],
            scene_frames_dropped=self.pacer.stats.dropped["scene"],
            joint_states_dropped=self.pacer.stats.dropped["joint_state"], stalls=self.pacer.stats.stalls,
            longest_stall_ms=self.pacer.stats.longest_stall_ns * 1e-6,
            max_behind_ms=self.pacer.stats.max_behind_ns * 1e-6,
            command_age_ms_median=self._command_age_ms(50), command_age_ms_p99=self._command_age_ms(99),
            # sent -> received by this process (its own scheduling delay; no part of the control stack's latency)
            command_receive_delay_ms_p99=self._command_age_ms(99, self._receive_delays),
            command_receive_delay_ms_max=self._command_age_ms(100, self._receive_delays),
            ack_wait_fraction=self.stats["ack_wait_s"] / max(wall_elapsed, 1e-9),
            compute_fraction=self.stats["compute_s"] / max(wall_elapsed, 1e-9),
            publish_fraction=self.stats["publish_s"] / max(wall_elapsed, 1e-9),
        )
        getattr(self.diag, level)(message, **values)

    # ------------------------------------------------------------------------------------------ loop
    def _emit(self, publisher, msg) -> None:
        self._out.append((publisher, msg))

    def _flush(self) -> None:
        """Hand the computed messages to the publishing thread (in order): the next frame is computed while
        these are serialized and sent."""
        out, self._out = self._out, []
        if self._publisher_thread is None:
            for publisher, msg in out:
                try:
                    publisher.publish(msg)
                except Exception:  # noqa: BLE001 - the context was shut down (SIGTERM) mid-batch: stop quietly
                    if rclpy.ok():
                        raise
                    return
            return
        self._publish_queue.put(out)

    def _publish_worker(self) -> None:
        while True:
            batch = self._publish_queue.get()
            try:
                if batch is None:
                    return
                for publisher, msg in batch:
                    publisher.publish(msg)
            except Exception as exc:  # noqa: BLE001 - a failed publish (e.g. at shutdown) must not hang the loop
                if rclpy.ok():
                    self.get_logger().error(f"publishing failed: {exc}")
            finally:
                self._publish_queue.task_done()

    def _build_event(self, t_ns: int, events: list[str], stamp) -> None:
        if self.pub_clock is not None:
            self._emit(self.pub_clock, Clock(clock=stamp))
        self._build_arm_events()
        if "joint_state" in events:
            self._publish_joint_states(stamp)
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
            self._publish_truth(stamp)
        if "hand" in events:
            self._publish_hand_features(stamp)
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
        self._flush()
        self.stats["compute_s"] += t1 - t0
        self.stats["publish_s"] += time.monotonic() - t1

    def _compute(self) -> tuple[int, int | None]:
        """Advance and build the messages of the next event; in acknowledged lockstep, of every event up to
        and including the next hand frame. Returns (sim time, stamp of that hand frame or None)."""
        while True:
            with self._cond:
                t_ns, events = self.sim.advance()
                closures = self.valve.deadman_closures
                self.sim.nozzle_open = self.valve.update(t_ns)
            if self.valve.deadman_closures > closures:
                self.cmd_diag.error("nozzle closed by its deadman: no nozzle command for "
                                    f"{self.p.nozzle_timeout:.3f} s of sim time", sim_time=t_ns * 1e-9,
                                    deadman_closures=self.valve.deadman_closures)
            stamp = ns_to_stamp(self.stamp_ns(t_ns))
            self._build_event(t_ns, events, stamp)
            if not self.ack_topics:
                return t_ns, None
            if "hand" in events:
                return t_ns, stamp_to_ns(stamp)
            if self.sim.finished():
                return t_ns, None

    def _await(self, stamp_ns: int) -> None:
        t0 = time.monotonic()
        answered = self._wait_acks(stamp_ns)
        self.stats["ack_wait_s"] += time.monotonic() - t0
        if answered or not self.running():
            return
        self.stats["lockstep_timeouts"] += 1
        missing = [t for t in self.ack_topics if self._acks[t] < stamp_ns]
        control = [t for t in missing if t == topics.JOINT_VELOCITY_CMD]  # the arm's own command did not come
        missing += [t for t in self.scene_ack_topics if self._acks[t] < self._scene_required]
        self.ack_diag.warn(f"lockstep timeout: no ack from {missing}",
                           lockstep_timeouts=self.stats["lockstep_timeouts"])
        if self._recorder_ack in missing:  # a recorder that stopped answering must not slow the run to a crawl
            self._recorder_misses += 1
            if self._recorder_misses >= RECORDER_MISSES:
                self.ack_topics.remove(self._recorder_ack)
                self.ack_diag.warn(f"the recorder's progress ({self._recorder_ack}) did not come within the lockstep "
                                   f"timeout {RECORDER_MISSES} frames in a row: the run goes on without waiting for "
                                   "it (the bag may miss frames)")
                self._recorder_ack = ""
        else:
            self._recorder_misses = 0
        if control:
            # The control chain did not answer the frame: it is stalled or dead. The arm must not go on at its
            # last velocity (with the nozzle open) for each second-long wait: stop it and close the nozzle now.
            with self._cond:
                t_ns = self.sim.t_ns
                self.sim.arm.halt(t_ns)
                self.valve.close_now(t_ns)
                self.sim.nozzle_open = False
            self.stats["lockstep_halts"] += 1
            self.ack_diag.error("lockstep timeout: no joint command for the frame: arm stopped, nozzle closed",
                                lockstep_halts=self.stats["lockstep_halts"], sim_time=t_ns * 1e-9)

    def run(self) -> str:
        """The simulation loop (call from the main thread while an executor spins the node elsewhere)."""
        self.publish_leaves()
        if self.lockstep:
            self._wait_startup()
        self._wall_start_ns = time.time_ns()
        wall0 = time.monotonic()
        reason = (self._run_lockstep if self.lockstep else self._run_realtime)(wall0)
        if self._publisher_thread is not None:
            self._publish_queue.put(None)
            self._publisher_thread.join(timeout=5.0)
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

    def _periodic_status(self, wall0: float) -> None:
        now = time.monotonic()
        if now < self._next_status:
            return
        self._next_status = now + self.p.status_period
        stats = self.pacer.stats
        dropped = stats.dropped["hand"] + stats.dropped["scene"]
        level, message = "ok", "running"
        if stats.stalls > self._status_seen["stalls"]:
            level, message = "error", "running: the simulator stalled (see the realtime status)"
        elif dropped > self._status_seen["dropped"]:
            level, message = "warn", "running: camera frames dropped (the simulator could not keep up)"
        self._status_seen = {"stalls": stats.stalls, "dropped": dropped}
        self._status(level, message, now - wall0)
        self.publish_leaves()

    def _run_lockstep(self, wall0: float) -> str | None:
        """Lockstep pipelining: a command answering the frame stamped t acts at t + frame period + latency, i.e.
        after the next frame, so the next frame (and the joint states, truth and clock before it) can be
        computed while the graph is still answering; it is only published once the graph has answered."""
        sim = self.sim
        self._next_status = wall0 + self.p.status_period
        self._status_seen = {"stalls": 0, "dropped": 0}
        reason = None
        awaiting: int | None = None  # stamp of the published hand frame not yet answered
        while self.running():
            reason = sim.finished()
            if reason:
                break
            t0 = time.monotonic()
            t_ns, hand_stamp = self._compute()
            self.stats["compute_s"] += time.monotonic() - t0
            if awaiting is not None:
                self._await(awaiting)
            t0 = time.monotonic()
            with self._cond:  # before the frame goes out: its answer may come back at once
                self._awaiting_stamp = hand_stamp
                self._published_ns = t_ns
            self._flush()
            self.stats["publish_s"] += time.monotonic() - t0
            awaiting = hand_stamp
            self._send_after_hand()
            if self._pending_scene_stamp is not None:
                with self._cond:
                    self._scene_required = self._pending_scene_stamp
                self._pending_scene_stamp = None
            self._periodic_status(wall0)
        if awaiting is not None and self.running():
            self._await(awaiting)
        return reason

    def _run_realtime(self, wall0: float) -> str | None:
        """Realtime: sleep until the next event is due, then integrate to it and produce what is still worth
        producing (`pacing.RealtimePacer`); when the loop comes back late it catches up event by event."""
        sim = self.sim
        self._next_status = wall0 + self.p.status_period
        self._status_seen = {"stalls": 0, "dropped": 0}
        reason = sim.finished()
        while self.running() and not reason:
            self._command_reader.take_all()  # first: what arrived acts at its arrival time, the hand frame sees it
            now_ns = self._now_sim_ns()
            wait_ns = sim.next_event_ns() - now_ns
            hand_ns = sim.next_time("hand")
            lead_ns = self._ahead_lead_ns
            ahead_due = self._ahead is None and sim.config.render_hand
            if ahead_due and 0 < hand_ns - now_ns <= lead_ns:
                self._render_hand_ahead(hand_ns)
                continue
            if wait_ns > 0:  # asleep until the next event, or until the next hand frame is to be rendered
                until = min(wait_ns, hand_ns - now_ns - lead_ns) if ahead_due else wait_ns
                time.sleep(min(max(until, 0) * 1e-9, 0.05))
                continue
            t0 = time.monotonic()
            with self._cond:
                t_ns, events = sim.advance()  # the commands that arrived meanwhile act at their arrival times
            reason = sim.finished()
            with self._cond:
                closures = self.valve.deadman_closures
                sim.nozzle_open = self.valve.update(t_ns)
            kept, dropped = self.pacer.select(t_ns, events, self._now_sim_ns(), sim.next_times())
            if self.valve.deadman_closures > closures:
                self.cmd_diag.error("nozzle closed by its deadman: no nozzle command for "
                                    f"{self.p.nozzle_timeout:.3f} s", sim_time=t_ns * 1e-9,
                                    deadman_closures=self.valve.deadman_closures)
            if dropped and ("hand" in dropped or "scene" in dropped):
                self.pacing_diag.warn("camera frames dropped: the simulator is behind the wall clock",
                                      hand_dropped=self.pacer.stats.dropped["hand"],
                                      scene_dropped=self.pacer.stats.dropped["scene"],
                                      behind_ms=(self._now_sim_ns() - t_ns) * 1e-6)
            for stall in self.pacer.pop_finished_stalls():
                self.pacing_diag.error(
                    f"simulator stalled: {stall.behind_ns * 1e-6:.0f} ms behind the wall clock at sim time "
                    f"{stall.start_ns * 1e-9:.3f} s ({stall.hand_dropped} hand, {stall.scene_dropped} scene frames "
                    "dropped)", stalls=self.pacer.stats.stalls, behind_ms=stall.behind_ns * 1e-6)
            self._build_event(t_ns, kept, ns_to_stamp(self.stamp_ns(t_ns)))
            self.stats["compute_s"] += time.monotonic() - t0
            t0 = time.monotonic()
            with self._cond:
                self._published_ns = t_ns
            self._flush()
            self.stats["publish_s"] += time.monotonic() - t0
            self._send_after_hand()
            self._periodic_status(wall0)
        return reason


class SceneWorker:
    """Renders and publishes the scene camera's frames in a thread of their own (realtime): one at a time; a frame
    due while the previous one is still being rendered is dropped (counted by the caller), as a camera drops it."""

    def __init__(self, node: SimulatorNode):
        self.node = node
        self._jobs: queue.Queue = queue.Queue(maxsize=1)
        self._busy = threading.Event()
        self.thread = threading.Thread(target=self._work, daemon=True, name="scene-camera")
        self.thread.start()

    def submit(self, t: float, stamp) -> bool:
        if self._busy.is_set():
            return False
        self._busy.set()
        self._jobs.put((t, stamp))
        return True

    def stop(self) -> None:
        self._jobs.put(None)
        self.thread.join(timeout=2.0)

    def _work(self) -> None:
        node = self.node
        while True:
            job = self._jobs.get()
            if job is None:
                return
            t, stamp = job
            try:
                img = node.sim.render("scene", t)
                frame = topics.SCENE_CAMERA_OPTICAL
                node.pub_scene_info.publish(camera_to_camera_info(node.sim.scenario.scene.camera, stamp=stamp,
                                                                  frame_id=frame))
                node.pub_scene.publish(array_to_image(img, "rgb8", stamp=stamp, frame_id=frame))
                node.stats["scene_frames"] += 1
            except Exception as exc:  # noqa: BLE001 - the context shut down mid-frame, or a render error: say it
                if rclpy.ok():
                    node.get_logger().error(f"scene camera frame failed: {exc}")
            finally:
                self._busy.clear()


class CommandReader:
    """The arm's and the nozzle's command subscriptions of the realtime simulator, on a node of their own that no
    executor spins: the simulation loop takes what arrived (`take_all`) right before each integration step, so
    no command reaches the physics after its arrival time has been integrated past. The node is
    `<simulator>_commands`, in the simulator's namespace; it takes no remappings of the command line (the
    simulator node's own name remapping would clash)."""

    def __init__(self, sim_node: Node):
        ns = sim_node.get_namespace()
        self.node = rclpy.create_node(f"{sim_node.get_name()}_commands", namespace=ns if ns != "/" else None,
                                      context=sim_node.context, use_global_arguments=False,
                                      start_parameter_services=False)

    def take_all(self) -> int:
        """Hand every message waiting on the subscriptions to its callback (msg, info); returns how many."""
        n = 0
        for sub in self.node.subscriptions:
            while True:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                sub.callback(*got)
                n += 1
        return n

    def destroy(self) -> None:
        self.node.destroy_node()


def main(args=None) -> int:
    # SIGINT/SIGTERM only set a flag (no KeyboardInterrupt raised wherever the signal lands, e.g. inside a
    # take_message, issue 14.10); the run loop watches it, ends, and publishes the final status (what the run
    # did until the stop) before the context goes.
    stop = StopFlag().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = SingleThreadedExecutor()
    spinner = None
    code = 0
    try:
        node = SimulatorNode()
        node.stop_flag = stop
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
        spinner.start()
        node.run()
        time.sleep(0.2)  # let the final messages leave
    except ExternalShutdownException:
        pass
    except (InvalidInputError, ParameterError) as exc:
        print(f"simulator: invalid configuration: {exc}", file=sys.stderr)
        code = 2
    except Exception:
        if rclpy.ok() and not stop:  # a real error; after SIGINT/SIGTERM a publish may race the context shutdown
            raise
    finally:
        rclpy.try_shutdown()  # wakes the executor (the stop thread may be shutting it down too)
        executor.shutdown(timeout_sec=2.0)
        if spinner is not None:
            spinner.join(timeout=2.0)
        if node is not None:
            if node._command_reader is not None:
                node._command_reader.destroy()
            node.destroy_node()
    return code


def _spin(executor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except Exception:  # noqa: BLE001 - a callback racing the context shutdown after a stop signal
        if rclpy.ok():
            raise


if __name__ == "__main__":
    sys.exit(main())
