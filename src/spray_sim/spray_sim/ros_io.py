"""The simulator node's rclpy plumbing (no logic of its own): the outgoing message batch and its publishing thread,
the realtime scene camera's thread, the realtime command reader, and the raw subscriptions of the lockstep ack
topics other than the joint commands."""

from __future__ import annotations

import queue
import threading

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from spray_core.errors import InvalidInputError

from .lockstep import cdr_header_stamp_ns, header_message_class
from .truth_messages import camera_messages


class Outbox:
    """(publisher, message) pairs computed ahead (`emit`), published in order by `flush` when the lockstep gate
    opens. (Publishing from a thread of its own was tried and removed: no measurable gain, rclpy holds the GIL.)"""

    def __init__(self):
        self._out: list = []

    def emit(self, publisher, msg) -> None:
        self._out.append((publisher, msg))

    def flush(self) -> None:
        out, self._out = self._out, []
        for publisher, msg in out:
            try:
                publisher.publish(msg)
            except Exception:  # noqa: BLE001 - the context was shut down (SIGTERM) mid-batch: stop quietly
                if rclpy.ok():
                    raise
                return


class SceneWorker:
    """Renders and publishes the scene camera's frames in a thread of their own (realtime): one at a time; a frame
    due while the previous one is still being rendered is dropped (counted by the caller), as a camera drops it.
    `node`: the simulator node (its sim, scene publishers, stats and logger)."""

    def __init__(self, node):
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
                info, msg = camera_messages(node.sim, "scene", node.sim.render("scene", t), stamp)
                node.pub_scene_info.publish(info)
                node.pub_scene.publish(msg)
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
        self.node = rclpy.create_node(
            f"{sim_node.get_name()}_commands",
            namespace=ns if ns != "/" else None,
            context=sim_node.context,
            use_global_arguments=False,
            start_parameter_services=False,
        )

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


class RawAckSubscriptions:
    """The lockstep ack topics read raw (all but `skip`, the joint commands): each subscribed once its type is
    known from the graph (`resolve`, called until all are), with its publishers' reliability; a type that does
    not start with a std_msgs/Header is reported once on `diag` and never subscribed (`bad`). Each message's
    header stamp, read from its CDR bytes, goes to `on_stamp(topic, stamp_ns)`, which raises InvalidInputError
    for a stamp that acknowledges nothing (reported on `diag`, as an unreadable message is)."""

    def __init__(self, node: Node, topics, skip, on_stamp, diag):
        self._node = node
        self._topics = topics  # callable: the ack topics now (the recorder's may be dropped)
        self._skip = (skip,) if isinstance(skip, str) else tuple(skip)  # the joint commands (one topic per arm)
        self._on_stamp = on_stamp
        self._diag = diag
        self.subs: dict[str, object] = {}
        self.bad: set[str] = set()

    def wanted(self) -> bool:
        return any(t not in self._skip for t in self._topics())

    def matched(self, topic: str) -> bool:
        """Its subscription exists and has a publisher."""
        return topic in self.subs and self.subs[topic].get_publisher_count() > 0

    def resolve(self) -> None:
        pending = [t for t in self._topics() if t not in self._skip and t not in self.subs]
        if not pending:
            return
        node = self._node
        graph = dict(node.get_topic_names_and_types())
        for topic in pending:
            types = graph.get(topic)
            if not types or topic in self.bad:
                continue
            try:
                cls = header_message_class(types[0])
            except InvalidInputError as exc:
                self.bad.add(topic)
                self._diag.error(f"ack topic {topic} cannot acknowledge frames: {exc}")
                continue
            infos = node.get_publishers_info_by_topic(topic)
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            profile = QoSProfile(
                depth=10, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
            )
            self.subs[topic] = node.create_subscription(
                cls, topic, lambda data, t=topic: self._receive(t, data), profile, raw=True
            )
            node.get_logger().info(f"lockstep: acks from {topic} ({types[0]}, raw CDR header stamp)")

    def _receive(self, topic: str, data: bytes) -> None:
        try:
            self._on_stamp(topic, cdr_header_stamp_ns(bytes(data)))
        except InvalidInputError as exc:
            self._diag.error(f"bad ack on {topic}: {exc}")


class NodeGraph:
    """`lockstep.StartupGraph` answered from rclpy: the node's graph, its raw ack subscriptions, the hand image's
    publisher."""

    def __init__(self, node: Node, raw_acks: RawAckSubscriptions, image_publishers):
        self._node, self._raw_acks = node, raw_acks
        self._images = [image_publishers] if not isinstance(image_publishers, (list, tuple)) else image_publishers

    def count_publishers(self, topic: str) -> int:
        return self._node.count_publishers(topic)

    def count_subscribers(self, topic: str) -> int:
        return self._node.count_subscribers(topic)

    def subscriber_nodes(self, topic: str) -> list[str]:
        return [i.node_name for i in self._node.get_subscriptions_info_by_topic(topic)]

    def raw_ack_matched(self, topic: str) -> bool:
        return self._raw_acks.matched(topic)

    def image_subscribed(self) -> bool:
        """Every arm's hand image has a subscriber."""
        return all(pub.get_subscription_count() > 0 for pub in self._images)
