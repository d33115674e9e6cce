"""The simulator's lockstep protocol without ROS: which topics owe an acknowledgement of which frame, the wait for
them, what a message acknowledges, and the start-up handshake's decision.

After each eye-in-hand frame the simulator waits (`AckGate.wait`) until every ack topic has carried a message
whose header.stamp is >= that frame's stamp (an ack of an older frame answers no newer one; acks only ever move a
topic's mark forward), or `lockstep_timeout` wall seconds. Scene ack topics are held to the newest published scene
frame instead (`AckGate.scene_required`). A timed-out frame tells who owes it (`AckGate.timed_out`): without the
joint command the control chain is stalled or dead; a recorder that misses RECORDER_MISSES timed-out frames
(without an intervening timeout it answered) is waited for no more.

Acks on topics other than the joint commands are read from the raw CDR bytes (`cdr_header_stamp_ns`): only types
whose first field is a std_msgs/Header can carry one (`header_message_class`).

    gate = AckGate(["/arm/joint_velocity_cmd"], control_topic="/arm/joint_velocity_cmd")
    gate.ack("/arm/joint_velocity_cmd", stamp)             # from the subscription's thread
    if not gate.wait(frame_stamp, timeout_s, running):     # from the loop
        timeout = gate.timed_out(frame_stamp)
"""

from __future__ import annotations

import importlib
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

from spray_core.errors import InvalidInputError
from spray_core.ros import topics  # names only, no rclpy

HEADER_TYPES = ("std_msgs/Header", "std_msgs/msg/Header")
RECORDER_MISSES = 3  # lockstep timeouts in a row after which a silent recorder is waited for no more
POLL_S = 0.05  # how often a wait looks at the stop request (the acks themselves wake it at once)


def cdr_header_stamp_ns(data: bytes) -> int:
    """Stamp (ns) of a serialized message whose first field is a std_msgs/Header: CDR encapsulation (4 bytes:
    0x00 0x00 big endian, 0x00 0x01 little endian), then int32 sec, uint32 nanosec."""
    if len(data) < 12:
        raise InvalidInputError(f"CDR message too short for a header: {len(data)} bytes")
    fmt = "<iI" if data[1] & 0x01 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def header_message_class(type_name: str):
    """'pkg/msg/Type' -> its Python message class, if its first field is a std_msgs/Header (a type that can
    acknowledge a frame); InvalidInputError otherwise (also for a type that cannot be imported)."""
    parts = type_name.split("/")
    if len(parts) != 3:
        raise InvalidInputError(f"cannot import message type {type_name!r}")
    try:
        cls = getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
        fields = list(cls.get_fields_and_field_types().items())
    except (ImportError, AttributeError) as exc:
        raise InvalidInputError(str(exc)) from exc
    if not fields or fields[0][1] not in HEADER_TYPES:
        raise InvalidInputError(f"type {type_name} does not start with a std_msgs/Header")
    return cls


def ack_topics(
    frame_topics, scene_topics, recorder_topic: str = "", scene_frames: bool = True
) -> tuple[list[str], list[str], str]:
    """(hand frame ack topics, scene frame ack topics, recorder topic) of the lockstep parameters; '' entries go
    (a YAML [] arrives as an unset value, None: rclpy cannot type an empty list), and without a hand frame ack
    topic the run free-runs: nothing is acknowledged. `recorder_topic` (the recorder's progress, when waited
    for) owes each hand frame too; the scene ack topics only when scene frames are published."""
    frame = [t for t in (frame_topics or []) if t]
    recorder = recorder_topic if frame else ""
    if recorder and recorder not in frame:
        frame.append(recorder)
    # Scene frames are acknowledged too (by the scene localizer's crops, stamped with the scene image), so a
    # slow localizer is waited for instead of dropping frames: the run stays deterministic under load.
    scene = [t for t in (scene_topics or []) if t] if frame and scene_frames else []
    return frame, scene, recorder


@dataclass(frozen=True)
class Timeout:
    """Who owed a frame that was not answered in time."""

    missing: list[str]  # the frame's ack topics, then the scene ack topics, that did not answer
    control: bool  # the joint command did not come: the control chain is stalled or dead
    recorder_dropped: str  # the recorder's topic, when this timeout made it the RECORDER_MISSES-th in a row


class AckGate:
    """The table of owed acknowledgements: the newest stamp each ack topic has carried, and the wait for a frame.

    `cond` guards the table and is notified by every ack (the node shares it with its own state); `clock`
    (steady seconds) and `cond` are injectable, so a test drives a wait without sleeping."""

    def __init__(
        self,
        frame_topics: Iterable[str],
        scene_topics: Iterable[str] = (),
        *,
        control_topic: str | Iterable[str],
        recorder_topic: str = "",
        cond: threading.Condition | None = None,
        clock: Callable[[], float] = time.monotonic,
        poll_s: float = POLL_S,
    ):
        self.frame_topics = list(frame_topics)  # owe an ack of each hand frame ([]: free-run)
        self.scene_topics = list(scene_topics)  # owe an ack of the newest published scene frame
        # the joint command topics (several arms: one each), read from the commands themselves
        self.control_topics = (control_topic,) if isinstance(control_topic, str) else tuple(control_topic)
        self.recorder_topic = recorder_topic  # '' when the recorder's progress is not waited for
        self.cond = cond or threading.Condition()
        self.latest: dict[str, int] = dict.fromkeys(self.frame_topics + self.scene_topics, -1)
        self.scene_required = -1  # stamp of the last published scene frame
        self.recorder_misses = 0  # timed-out frames in a row that the recorder's progress did not come for
        self._clock = clock
        self.poll_s = float(poll_s)

    @property
    def topics(self) -> list[str]:
        return self.frame_topics + self.scene_topics

    def ack(self, topic: str, stamp_ns: int) -> None:
        """`topic` carried a message stamped stamp_ns (ignored unless it is an ack topic)."""
        if topic not in self.latest:
            return
        with self.cond:
            if stamp_ns > self.latest[topic]:
                self.latest[topic] = stamp_ns
            self.cond.notify_all()

    def require_scene(self, stamp_ns: int) -> None:
        """The scene frame stamped stamp_ns is published: the scene ack topics owe it from now on."""
        with self.cond:
            self.scene_required = stamp_ns

    def missing(self, stamp_ns: int) -> list[str]:
        """The topics that still owe the hand frame stamped stamp_ns (and the required scene frame)."""
        with self.cond:
            return [t for t in self.frame_topics if self.latest[t] < stamp_ns] + [
                t for t in self.scene_topics if self.latest[t] < self.scene_required
            ]

    def answered(self, stamp_ns: int) -> bool:
        with self.cond:
            return all(self.latest[t] >= stamp_ns for t in self.frame_topics) and all(
                self.latest[t] >= self.scene_required for t in self.scene_topics
            )

    def wait(self, stamp_ns: int, timeout_s: float, running: Callable[[], bool] = lambda: True) -> bool:
        """Block until every ack topic answered stamp_ns: True; False after timeout_s (by `clock`) or when
        `running()` turns False."""
        deadline = self._clock() + timeout_s
        with self.cond:
            while running():
                if self.answered(stamp_ns):
                    return True
                left = deadline - self._clock()
                if left <= 0:
                    return False
                self.cond.wait(min(left, self.poll_s))
        return False

    def timed_out(self, stamp_ns: int) -> Timeout:
        """The frame stamped stamp_ns was not answered in time: who owed it. Counts the recorder's misses and
        drops its topic from the table at the RECORDER_MISSES-th in a row (a recorder that stopped answering must
        not slow the run to a crawl)."""
        with self.cond:
            frame = [t for t in self.frame_topics if self.latest[t] < stamp_ns]
            missing = frame + [t for t in self.scene_topics if self.latest[t] < self.scene_required]
            dropped = ""
            if self.recorder_topic and self.recorder_topic in missing:
                self.recorder_misses += 1
                if self.recorder_misses >= RECORDER_MISSES:
                    self.frame_topics.remove(self.recorder_topic)
                    dropped, self.recorder_topic = self.recorder_topic, ""
            else:
                self.recorder_misses = 0
        return Timeout(missing, any(t in frame for t in self.control_topics), dropped)


def run_pipelined(
    running: Callable[[], bool],
    finished: Callable[[], str | None],
    compute: Callable[[], tuple[int, int | None]],
    wait_for: Callable[[int], None],
    publish: Callable[[int, int | None], None],
    after: Callable[[], None],
) -> str | None:
    """The lockstep loop. A command answering the frame stamped t acts at t + frame period + latency, i.e. after
    the next frame, so the next frame (and the joint states, truth and clock before it) is computed (`compute()`
    -> (sim time, stamp of its hand frame or None)) while the graph still answers the last one published; it is
    published (`publish(sim time, stamp)`) only once that one is answered or timed out (`wait_for(stamp)`), and
    `after()` then sends what the frame held back. At the end the last frame is waited for too. Returns
    `finished()`'s reason, or None when `running()` turned False."""
    reason = None
    awaiting: int | None = None  # stamp of the published hand frame not yet answered
    while running():
        reason = finished()
        if reason:
            break
        t_ns, stamp = compute()
        if awaiting is not None:
            wait_for(awaiting)
        publish(t_ns, stamp)
        awaiting = stamp
        after()
    if awaiting is not None and running():
        wait_for(awaiting)
    return reason


# --------------------------------------------------------------------------------------------------- start-up


class StartupGraph(Protocol):
    """What the start-up decision reads from the ROS graph (the node answers from rclpy)."""

    def count_publishers(self, topic: str) -> int: ...
    def count_subscribers(self, topic: str) -> int: ...
    def subscriber_nodes(self, topic: str) -> Iterable[str]: ...
    def raw_ack_matched(self, topic: str) -> bool: ...  # its raw ack subscription exists and has a publisher
    def image_subscribed(self) -> bool: ...  # the hand image publisher has a subscriber


@dataclass(frozen=True)
class StartupNeeds:
    """What the first lockstep frame waits for (at most startup_timeout)."""

    acks: tuple[str, ...]  # every ack topic needs a publisher; those read raw, their subscription matched
    control_topic: str | tuple  # the ack topic(s) read from the commands themselves (not raw): one per arm
    recorded: tuple[str, ...] = ()  # with wait_for_recorder: each needs a subscription of recorder_node
    wait_for_recorder: bool = False
    recorder_node: str = ""
    observers: tuple[str, ...] = ()  # nodes that must have subscribed to one of `watched`
    watched: tuple[str, ...] = ()
    links: tuple[str, ...] = ()  # topics that need a publisher and a subscriber


def startup_needs(
    acks,
    publish_scene_camera: bool,
    truth_topics,
    wait_for_recorder: bool = False,
    recorder_node: str = "",
    nodes=(),
    links=(),
    arm_namespaces=("",),
) -> StartupNeeds:
    """The start-up handshake of the parameters: the ack topics (joint commands read directly), the topics a
    recording must hold from the first frame, the nodes (`startup_wait_for_nodes`) to have subscribed to one of
    the simulator's topics (`truth_topics` and the recorded ones), the links (`startup_wait_for_topics`)."""
    arms = [topics.ArmTopics(ns) for ns in arm_namespaces]
    recorded = [topics.CLOCK] + [t for a in arms for t in (a.HAND_IMAGE, a.HAND_INFO, a.JOINT_STATES)]
    if publish_scene_camera:
        recorded += [topics.SCENE_IMAGE, topics.SCENE_INFO]
    return StartupNeeds(
        acks=tuple(acks),
        control_topic=tuple(a.JOINT_VELOCITY_CMD for a in arms),
        recorded=tuple(recorded),
        wait_for_recorder=bool(wait_for_recorder),
        recorder_node=recorder_node,
        observers=tuple(n for n in (nodes or []) if n),
        watched=tuple(recorded + list(truth_topics)),
        links=tuple(t for t in (links or []) if t),
    )


def startup_wanted(needs: StartupNeeds) -> bool:
    """Whether the first frame waits for anything: ack topics (then an image subscriber too), the recorder, the
    observer nodes or the links. Free-run without any of them starts at once."""
    return bool(needs.acks or needs.wait_for_recorder or needs.observers or needs.links)


def startup_ready(needs: StartupNeeds, graph: StartupGraph, bad_acks: Iterable[str] = ()) -> bool:
    """Whether the graph is ready for the first frame; `bad_acks`: ack topics whose type cannot acknowledge. An
    image subscriber is awaited only with ack topics (a lockstep loop answers the images); free-run waits only for
    what it was asked to."""
    ready = all(graph.count_publishers(t) > 0 for t in needs.acks)
    if needs.wait_for_recorder:
        # A recording must hold the whole run: its first frame included.
        ready = ready and all(needs.recorder_node in graph.subscriber_nodes(t) for t in needs.recorded)
    # Observers such as the evaluator: one of their subscriptions seen, the rest of their endpoints are announced
    # with it (a loaded machine once had the evaluator match 1.8 s into the run).
    subscribers = {name for t in needs.watched for name in graph.subscriber_nodes(t)}
    ready = ready and all(name in subscribers for name in needs.observers)
    ready = ready and all(graph.count_publishers(t) > 0 and graph.count_subscribers(t) > 0 for t in needs.links)
    # raw ack subscriptions: created once the type is known from the graph, then matched
    bad = set(bad_acks)
    control = (needs.control_topic,) if isinstance(needs.control_topic, str) else needs.control_topic
    raw = [t for t in needs.acks if t not in control and t not in bad]
    ready = ready and all(graph.raw_ack_matched(t) for t in raw)
    return ready and (not needs.acks or graph.image_subscribed())


def wait_until(
    ready: Callable[[], bool],
    timeout_s: float,
    running: Callable[[], bool] = lambda: True,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    poll_s: float = POLL_S,
    settle_s: float = 0.2,
) -> bool:
    """Poll `ready()` every poll_s until it holds (then sleep settle_s, to let the matching finish both ways, and
    return True), for at most timeout_s or while `running()`; False when it never held."""
    deadline = clock() + timeout_s
    while running() and clock() < deadline:
        if ready():
            sleep(settle_s)
            return True
        sleep(poll_s)
    return False
