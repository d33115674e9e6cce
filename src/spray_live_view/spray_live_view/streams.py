"""What the live view serves (no rclpy): the ROS topics forwarded as they are (CDR, ros2msg schema), the camera
images it compresses, the channels it computes, and which ROS topics a set of watched channels needs.

The node subscribes a ROS topic only while a viewer watches a channel that needs it (`ros_inputs`): an unwatched
view costs the graph nothing, not even the planner's plan preview (published only while someone subscribes).
Raw images are never forwarded (0.9 and 3.8 MB a frame); their JPEGs are, on `<image topic>/compressed`.

A robot of several arms (`Catalogue.of(arm names)`): each arm's topics, hand camera, truth and computed channels in
its own namespace (/arm_rear/hand_camera/image_raw/compressed, /arm_rear/live_view/hand_overlay), beside what the
arms share (the scene camera, the crops and the scheduler's decisions, /tf, /diagnostics).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

from spray_core.ros import topics

# Channels the live view computes, in an arm's namespace (the single arm's: these).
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


@dataclass(frozen=True)
class ArmChannels:
    """One arm's share of the view: its topics (`topics.ArmTopics` of its namespace), its truth (the simulator's
    /sim/truth for the first arm, /sim/truth/<arm> for a further one) and its computed channels, in its namespace
    (/arm_rear/live_view/hand_overlay; the single arm's: /live_view/hand_overlay)."""

    name: str  # the arm's name, "" for the single arm of the root namespace
    index: int  # its place in the robot file (the truth of arm 0 is /sim/truth's own)

    @cached_property  # built once: read on every message
    def arm_topics(self) -> topics.ArmTopics:
        return topics.ArmTopics(self.name)

    def truth(self, name: str) -> str:
        return topics.arm_truth_topic(self.name, self.index, name)

    def _own(self, name: str) -> str:
        return topics.arm_topic(self.name, f"live_view/{name}")

    @cached_property
    def hand_overlay(self) -> str:
        return self._own("hand_overlay")

    @cached_property
    def feature_error(self) -> str:
        return self._own("feature_error")

    @cached_property
    def spray_markers(self) -> str:
        return self._own("spray_markers")

    @cached_property
    def hand(self) -> ImageStream:
        return ImageStream(self.arm_topics.HAND_IMAGE, "hand")

    def forwards(self, several: bool) -> tuple[Forward, ...]:
        t = self.arm_topics
        own = (
            Forward(t.HAND_INFO, "sensor_msgs/msg/CameraInfo", "view"),
            Forward(t.JOINT_STATES, "sensor_msgs/msg/JointState", "view"),
            Forward(t.FEATURES, "spray_interfaces/msg/MomentFeatures", "reliable"),
            Forward(t.TWIST_CMD, "geometry_msgs/msg/TwistStamped", "reliable"),
            Forward(t.NOZZLE, "std_msgs/msg/Bool", "reliable"),
            Forward(t.DRIVER_STATUS, "diagnostic_msgs/msg/DiagnosticStatus", "reliable"),
            Forward(t.PATH, "nav_msgs/msg/Path", "latched"),
            Forward(t.IMAGE_WAYPOINTS, "geometry_msgs/msg/PolygonStamped", "latched"),
            Forward(t.TASK_STATE, "spray_interfaces/msg/SprayTaskState", "events"),
            Forward(self.truth("nozzle"), "geometry_msgs/msg/PointStamped", "reliable"),
            Forward(self.truth("spray_spot"), "geometry_msgs/msg/PointStamped", "reliable"),
            Forward(self.truth("spray_error"), "geometry_msgs/msg/Vector3Stamped", "reliable"),
        )
        # several arms: the crops the scheduler gave this one (with one arm they are /perception/crops itself)
        share = (Forward(t.ARM_CROPS, "spray_interfaces/msg/CropArray", "reliable"),) if several else ()
        return own + share

    def derived(self) -> tuple[Derived, ...]:
        t = self.arm_topics
        return (
            Derived(self.hand_overlay, "foxglove.ImageAnnotations", (t.FEATURES, t.IMAGE_WAYPOINTS)),
            Derived(self.feature_error, "geometry_msgs/msg/Vector3Stamped", (t.FEATURES, t.IMAGE_WAYPOINTS)),
            Derived(
                self.spray_markers,
                "visualization_msgs/msg/MarkerArray",
                (self.truth("nozzle"), self.truth("spray_spot"), t.NOZZLE),
            ),
        )

    def not_served(self) -> tuple[str, ...]:
        """The raw hand images (compressed instead) and the joint velocity command, which the view would only
        mirror back (the nozzle and the twist are shown, read-only)."""
        return (self.arm_topics.HAND_IMAGE, self.arm_topics.JOINT_VELOCITY_CMD)


def _shared_forwards(several: bool) -> tuple[Forward, ...]:
    """What the arms share: the scene camera's crops, the platform, /diagnostics, the row's truth, the transforms,
    the robot description; with several arms also the crop scheduler's decisions."""
    decisions = (Forward(topics.SCHEDULER_DECISIONS, "diagnostic_msgs/msg/DiagnosticArray", "events"),)
    return (
        Forward(topics.SCENE_INFO, "sensor_msgs/msg/CameraInfo", "view"),
        Forward(topics.CROPS, "spray_interfaces/msg/CropArray", "reliable"),
        Forward(topics.PLATFORM_VELOCITY, "geometry_msgs/msg/TwistWithCovarianceStamped", "reliable"),
        Forward(topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "events"),
        Forward(topics.truth_topic("leaves"), "visualization_msgs/msg/MarkerArray", "latched"),
        Forward(topics.TF, "tf2_msgs/msg/TFMessage", "tf"),
        Forward(topics.TF_STATIC, "tf2_msgs/msg/TFMessage", "latched"),
        Forward(topics.ROBOT_DESCRIPTION, "std_msgs/msg/String", "latched"),
    ) + (decisions if several else ())


SCENE = ImageStream(topics.SCENE_IMAGE, "scene")


@dataclass(frozen=True)
class Catalogue:
    """Everything the live view serves for a robot of these arms (`arm_names`, front first, as in its robot file;
    ("",): the one-arm robot)."""

    arms: tuple[ArmChannels, ...]
    forwards: tuple[Forward, ...]
    images: tuple[ImageStream, ...]
    derived: tuple[Derived, ...]
    not_served: tuple[str, ...]

    @classmethod
    def of(cls, arm_names=("",)) -> Catalogue:
        names = tuple(arm_names) or ("",)
        arms = tuple(ArmChannels(name, k) for k, name in enumerate(names))
        several = len(arms) > 1
        return cls(
            arms=arms,
            forwards=_shared_forwards(several) + tuple(f for a in arms for f in a.forwards(several)),
            images=tuple(a.hand for a in arms) + (SCENE,),
            derived=tuple(d for a in arms for d in a.derived()),
            not_served=tuple(t for a in arms for t in a.not_served()) + (topics.SCENE_IMAGE,),
        )

    def channel_topics(self) -> list[str]:
        return channel_topics(self.forwards, self.images, self.derived)

    def ros_inputs(self, watched: Iterable[str]) -> set[str]:
        return ros_inputs(watched, self.forwards, self.images, self.derived)

    def ros_type(self, topic: str) -> str:
        return ros_type(topic, self.forwards, self.images)


ONE_ARM = Catalogue.of(("",))  # the single arm's (root namespace): what the shipped layout reads
FORWARDS, IMAGES, DERIVED, NOT_SERVED = ONE_ARM.forwards, ONE_ARM.images, ONE_ARM.derived, ONE_ARM.not_served
HAND = ONE_ARM.arms[0].hand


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


def ros_type(topic: str, forwards=FORWARDS, images=IMAGES) -> str:
    """The ROS type name of an input topic."""
    for f in forwards:
        if f.topic == topic:
            return f.type_name
    if any(i.source == topic for i in images):
        return "sensor_msgs/msg/Image"
    raise KeyError(f"{topic} is no input of the live view")
