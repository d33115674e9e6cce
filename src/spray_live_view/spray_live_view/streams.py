"""What the live view serves (no rclpy): the ROS topics forwarded as they are (CDR, ros2msg schema), the camera
images it compresses, the channels it computes, and which ROS topics a set of watched channels needs.

The node subscribes a ROS topic only while a viewer watches a channel that needs it (`ros_inputs`): an unwatched
view costs the graph nothing, not even the planner's plan preview (published only while someone subscribes).
Raw images are never forwarded (0.9 and 3.8 MB a frame); their JPEGs are, on `<image topic>/compressed`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from spray_core.ros import topics

# Channels the live view computes.
HAND_OVERLAY = "/live_view/hand_overlay"  # foxglove.ImageAnnotations on the hand image: s, s*, the image path
FEATURE_ERROR = "/live_view/feature_error"  # geometry_msgs/Vector3Stamped: s - s* (px)
SPRAY_MARKERS = "/live_view/spray_markers"  # visualization_msgs/MarkerArray: nozzle, spray spot, spray line

# QoS kinds (the node maps them to spray_core.ros.qos profiles): "view" = best effort, newest only (a viewer
# never makes a publisher resend), "reliable", "latched" (transient local), "events" (deep, reliable).
QOS_KINDS = ("view", "reliable", "latched", "events", "tf")


@dataclass(frozen=True)
class Forward:
    """A ROS topic served as it is: the channel has the topic's name, the ros2msg schema of `type_name`."""

    topic: str
    type_name: str  # "pkg/msg/Type"
    qos: str

    def __post_init__(self):
        if self.qos not in QOS_KINDS:
            raise ValueError(f"{self.topic}: unknown QoS kind {self.qos!r} (one of {', '.join(QOS_KINDS)})")

    @property
    def latched(self) -> bool:
        return self.qos == "latched"


@dataclass(frozen=True)
class ImageStream:
    """A camera: its raw images, JPEG-compressed and rate-limited, on `channel` (sensor_msgs/CompressedImage)."""

    source: str
    camera: str  # "hand" | "scene": which rate setting applies

    @property
    def channel(self) -> str:
        return self.source + "/compressed"  # image_transport's name for it


@dataclass(frozen=True)
class Derived:
    """A channel computed from ROS topics."""

    channel: str
    schema: str  # the channel's schema name
    inputs: tuple[str, ...]


FORWARDS = (
    Forward(topics.ROOT.HAND_INFO, "sensor_msgs/msg/CameraInfo", "view"),
    Forward(topics.SCENE_INFO, "sensor_msgs/msg/CameraInfo", "view"),
    Forward(topics.ROOT.JOINT_STATES, "sensor_msgs/msg/JointState", "view"),
    Forward(topics.ROOT.FEATURES, "spray_interfaces/msg/MomentFeatures", "reliable"),
    Forward(topics.CROPS, "spray_interfaces/msg/CropArray", "reliable"),
    Forward(topics.PLATFORM_VELOCITY, "geometry_msgs/msg/TwistWithCovarianceStamped", "reliable"),
    Forward(topics.ROOT.TWIST_CMD, "geometry_msgs/msg/TwistStamped", "reliable"),
    Forward(topics.ROOT.NOZZLE, "std_msgs/msg/Bool", "reliable"),
    Forward(topics.ROOT.DRIVER_STATUS, "diagnostic_msgs/msg/DiagnosticStatus", "reliable"),
    Forward(topics.ROOT.PATH, "nav_msgs/msg/Path", "latched"),
    Forward(topics.ROOT.IMAGE_WAYPOINTS, "geometry_msgs/msg/PolygonStamped", "latched"),
    Forward(topics.ROOT.TASK_STATE, "spray_interfaces/msg/SprayTaskState", "events"),
    Forward(topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "events"),
    Forward(topics.truth_topic("leaves"), "visualization_msgs/msg/MarkerArray", "latched"),
    Forward(topics.truth_topic("nozzle"), "geometry_msgs/msg/PointStamped", "reliable"),
    Forward(topics.truth_topic("spray_spot"), "geometry_msgs/msg/PointStamped", "reliable"),
    Forward(topics.truth_topic("spray_error"), "geometry_msgs/msg/Vector3Stamped", "reliable"),
    Forward(topics.TF, "tf2_msgs/msg/TFMessage", "tf"),
    Forward(topics.TF_STATIC, "tf2_msgs/msg/TFMessage", "latched"),
    Forward(topics.ROBOT_DESCRIPTION, "std_msgs/msg/String", "latched"),
)
HAND = ImageStream(topics.ROOT.HAND_IMAGE, "hand")
SCENE = ImageStream(topics.SCENE_IMAGE, "scene")
IMAGES = (HAND, SCENE)
DERIVED = (
    Derived(HAND_OVERLAY, "foxglove.ImageAnnotations", (topics.ROOT.FEATURES, topics.ROOT.IMAGE_WAYPOINTS)),
    Derived(FEATURE_ERROR, "geometry_msgs/msg/Vector3Stamped", (topics.ROOT.FEATURES, topics.ROOT.IMAGE_WAYPOINTS)),
    Derived(
        SPRAY_MARKERS,
        "visualization_msgs/msg/MarkerArray",
        (topics.truth_topic("nozzle"), topics.truth_topic("spray_spot"), topics.ROOT.NOZZLE),
    ),
)
# What the live view never subscribes: the raw images (compressed instead) and the commands it would only
# mirror back (the joint velocity command; the nozzle and twist are shown, read-only).
NOT_SERVED = (topics.ROOT.HAND_IMAGE, topics.SCENE_IMAGE, topics.ROOT.JOINT_VELOCITY_CMD)

# ROS types of the inputs that are not forwarded themselves (the images).
INPUT_TYPES = {s.source: "sensor_msgs/msg/Image" for s in IMAGES}


def channel_topics(forwards=FORWARDS, images=IMAGES, derived=DERIVED) -> list[str]:
    """Every channel the live view advertises; ValueError when two share a name."""
    names = [f.topic for f in forwards] + [i.channel for i in images] + [d.channel for d in derived]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"channels advertised twice: {', '.join(dup)}")
    return names


def ros_inputs(watched: Iterable[str], forwards=FORWARDS, images=IMAGES, derived=DERIVED) -> set[str]:
    """The ROS topics to subscribe while the channels `watched` have viewers."""
    watched = set(watched)
    needed = {f.topic for f in forwards if f.topic in watched}
    needed |= {i.source for i in images if i.channel in watched}
    for d in derived:
        if d.channel in watched:
            needed |= set(d.inputs)
    return needed


def ros_type(topic: str, forwards=FORWARDS) -> str:
    """The ROS type name of an input topic."""
    for f in forwards:
        if f.topic == topic:
            return f.type_name
    if topic in INPUT_TYPES:
        return INPUT_TYPES[topic]
    raise KeyError(f"{topic} is no input of the live view")
