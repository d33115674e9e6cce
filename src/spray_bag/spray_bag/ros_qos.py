"""rclpy QoSProfile <-> the plain profile dicts of qos_yaml."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from spray_bag import qos_yaml


def _ns(d) -> int:
    return int(d.nanoseconds) if d is not None else 0


def profile_from_rclpy(p: QoSProfile) -> dict:
    return qos_yaml.make_profile(
        history=int(p.history),
        depth=int(p.depth),
        reliability=int(p.reliability),
        durability=int(p.durability),
        deadline_ns=_ns(p.deadline),
        lifespan_ns=_ns(p.lifespan),
        liveliness=int(p.liveliness),
        liveliness_lease_duration_ns=_ns(p.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(p.avoid_ros_namespace_conventions),
    )


def rclpy_from_profile(d: dict) -> QoSProfile:
    d = qos_yaml.normalize(d)
    history = qos_yaml.HISTORY.index(d["history"])
    if history not in (int(HistoryPolicy.KEEP_LAST), int(HistoryPolicy.KEEP_ALL)):
        history = int(HistoryPolicy.KEEP_LAST)
    depth = d["depth"] if d["depth"] > 0 else 10

    def dur(key):
        return Duration(nanoseconds=qos_yaml.duration_ns(d[key]))

    return QoSProfile(
        history=HistoryPolicy(history),
        depth=depth,
        reliability=ReliabilityPolicy(qos_yaml.RELIABILITY.index(d["reliability"])),
        durability=DurabilityPolicy(qos_yaml.DURABILITY.index(d["durability"])),
        deadline=dur("deadline"),
        lifespan=dur("lifespan"),
        liveliness=LivelinessPolicy(qos_yaml.LIVELINESS.index(d["liveliness"])),
        liveliness_lease_duration=dur("liveliness_lease_duration"),
        avoid_ros_namespace_conventions=d["avoid_ros_namespace_conventions"],
    )


def import_message_class(type_name: str):
    """'sensor_msgs/msg/Image' -> the generated Python class; UnknownTypeError naming what is missing."""
    import importlib

    from spray_bag.definitions import split_type_name
    from spray_bag.errors import UnknownTypeError

    package, namespace, name = split_type_name(type_name)
    module_name = f"{package}.{namespace}"
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownTypeError(
            f"unknown message type '{type_name}': no Python module '{module_name}' "
            f"({exc}); is the package built and sourced?"
        ) from exc
    cls = getattr(module, name, None)
    if cls is None:
        raise UnknownTypeError(f"unknown message type '{type_name}': module '{module_name}' has no '{name}'")
    return cls
