"""Topic and frame names of the spray stack: the one place for them (docs/ARCHITECTURE.md, Topics and Frames).

An arm's own topics (its hand camera, joint states, features, commands, nozzle, planner outputs) are relative, so
the arm's namespace moves its whole chain (`-r __ns:=/arm_rear`: /arm_rear/hand_camera/image_raw, ...); in the
root namespace, the single arm's, they resolve to the names of a one-arm robot (/hand_camera/image_raw). What the
robot shares (the clock, the scene camera and its crops, the platform's velocity, /tf, /robot_description,
/diagnostics, the simulator's truth) is absolute. A node outside an arm's namespace (the simulator, the crop
scheduler, the recorder) names an arm's topic with `arm_topic(namespace, name)`. Remap with
`--ros-args -r old:=new`.
"""

# Clock (lockstep simulator) ------------------------------------------------------------------------
CLOCK = "/clock"  # rosgraph_msgs/Clock

# Cameras (simulator or hardware) -------------------------------------------------------------------
HAND_IMAGE = "hand_camera/image_raw"  # sensor_msgs/Image, rgb8 640x480
HAND_INFO = "hand_camera/camera_info"  # sensor_msgs/CameraInfo
SCENE_IMAGE = "/scene_camera/image_raw"  # sensor_msgs/Image, rgb8 1296x966
SCENE_INFO = "/scene_camera/camera_info"  # sensor_msgs/CameraInfo

# Arm state -----------------------------------------------------------------------------------------
JOINT_STATES = "joint_states"  # sensor_msgs/JointState, >= 100 Hz

# Perception ----------------------------------------------------------------------------------------
FEATURES = "perception/features"  # spray_interfaces/MomentFeatures
CROPS = "/perception/crops"  # spray_interfaces/CropArray, frame base_link: every crop the scene camera sees
# the crops this arm is to spray (the planner's input): with one arm, in the root namespace, CROPS itself; with
# several, the crop scheduler's share for the arm (/arm_rear/perception/crops)
ARM_CROPS = "perception/crops"
# diagnostic_msgs/DiagnosticArray: the crop scheduler's decisions and reasons, for the audit
SCHEDULER_DECISIONS = "/scheduler/decisions"
# geometry_msgs/TwistWithCovarianceStamped, frame base_link: platform velocity over the ground
PLATFORM_VELOCITY = "/perception/platform_velocity"

# Commands ------------------------------------------------------------------------------------------
# geometry_msgs/TwistStamped, frame hand_camera_optical, stamp = the image it answers
TWIST_CMD = "servo/twist_cmd"
JOINT_VELOCITY_CMD = "arm/joint_velocity_cmd"  # sensor_msgs/JointState (names + velocity)
DRIVER_STATUS = "arm/driver_status"  # diagnostic_msgs/DiagnosticStatus: OK, DECELERATING_*, HALTED, STALE
NOZZLE = "spray/nozzle"  # std_msgs/Bool

# Planner outputs -----------------------------------------------------------------------------------
PATH = "planner/path"  # nav_msgs/Path
IMAGE_WAYPOINTS = "planner/image_waypoints"  # geometry_msgs/PolygonStamped: (u, v, s3) px per planned step
TASK_STATE = "planner/task_state"  # spray_interfaces/SprayTaskState

# Robot description and transforms (standard names and types, as robot_state_publisher and tf2_ros) -------------
ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/String, the URDF; transient local
TF = "/tf"  # tf2_msgs/TFMessage: the arm's joints (state publisher), odom -> base_link (odometry: the simulator)
TF_STATIC = "/tf_static"  # tf2_msgs/TFMessage, the fixed joints; transient local

# Every node ----------------------------------------------------------------------------------------
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray

# Simulator ground truth: evaluation and tests only, no controller subscribes below this prefix.
TRUTH_PREFIX = "/sim/truth"


def truth_topic(name: str) -> str:
    """`truth_topic("leaves")` -> "/sim/truth/leaves"."""
    name = name.strip("/")
    if not name:
        raise ValueError("truth topic name must not be empty")
    return f"{TRUTH_PREFIX}/{name}"


def arm_truth_topic(arm: str, index: int, name: str) -> str:
    """An arm's own truth (its nozzle, spray, joints, events): the first arm's (`index` 0, or the unnamed single
    arm) under /sim/truth, a further arm's under /sim/truth/<arm>: `arm_truth_topic("arm_rear", 1, "nozzle")` ->
    "/sim/truth/arm_rear/nozzle"."""
    return truth_topic(f"{arm}/{name}" if index > 0 and arm else name)


def arm_topic(namespace: str, name: str) -> str:
    """The absolute name of an arm's topic: `arm_topic("/arm_rear", JOINT_STATES)` -> "/arm_rear/joint_states";
    namespace "" or "/" (the single arm) -> "/joint_states". A shared (absolute) name is returned unchanged."""
    if name.startswith("/"):
        return name
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def each_arm_topics(names, namespaces) -> list[str]:
    """Topic names of a parameter made absolute: a relative one is every arm's (each of `namespaces`), an absolute
    one the robot's; '' entries kept (they mean none), each name once: `each_arm_topics(["/perception/crops",
    "perception/crops"], ["/arm_front", "/arm_rear"])` -> the scene localizer's and each arm's share; with one arm
    (namespace "") the second is the first."""
    out = []
    for name in names or []:
        out += [name] if not name or name.startswith("/") else [arm_topic(ns, name) for ns in namespaces]
    return list(dict.fromkeys(out))


def arm_frame(prefix: str, frame: str) -> str:
    """An arm's frame on a robot of several arms: `arm_frame("arm_rear/", NOZZLE_LINK)` -> "arm_rear/nozzle_link"
    (robot_state_publisher's frame_prefix); the robot's own frames (odom, base_link, the scene camera's) stay."""
    return frame if frame in ROBOT_FRAMES else f"{prefix}{frame}"


# Frames (REP-103) ---------------------------------------------------------------------------------
ODOM = "odom"  # fixed to the ground; the crop row lies along +x
BASE_LINK = "base_link"  # platform: x forward, y left, z up, z = 0 on the ground
ARM_BASE_LINK = "arm_base_link"  # arm mount (fixed transform, spray_core.arm_model)
HAND_CAMERA_LINK = "hand_camera_link"  # eye-in-hand camera body (REP-103: x along the optical axis)
HAND_CAMERA_OPTICAL = "hand_camera_optical"  # eye-in-hand camera, optical (z along the view, x right, y down)
NOZZLE_LINK = "nozzle_link"  # nozzle tip, z along the spray
SCENE_CAMERA_LINK = "scene_camera_link"  # scene camera body (x along the optical axis)
SCENE_CAMERA_OPTICAL = "scene_camera_optical"  # forward-looking scene camera, optical

ALL_TOPICS = (
    CLOCK,
    HAND_IMAGE,
    HAND_INFO,
    SCENE_IMAGE,
    SCENE_INFO,
    JOINT_STATES,
    FEATURES,
    CROPS,
    PLATFORM_VELOCITY,
    TWIST_CMD,
    JOINT_VELOCITY_CMD,
    NOZZLE,
    PATH,
    IMAGE_WAYPOINTS,
    TASK_STATE,
    ARM_CROPS,
    SCHEDULER_DECISIONS,
    ROBOT_DESCRIPTION,
    TF,
    TF_STATIC,
    DIAGNOSTICS,
)
# an arm's own topics (relative): what `ArmTopics` resolves
ARM_TOPIC_NAMES = (
    "HAND_IMAGE",
    "HAND_INFO",
    "JOINT_STATES",
    "FEATURES",
    "ARM_CROPS",
    "TWIST_CMD",
    "JOINT_VELOCITY_CMD",
    "DRIVER_STATUS",
    "NOZZLE",
    "PATH",
    "IMAGE_WAYPOINTS",
    "TASK_STATE",
)


class ArmTopics:
    """The absolute names of one arm's topics, for a node outside the arm's namespace (the simulator, the crop
    scheduler, a bag reader): `ArmTopics("/arm_rear").JOINT_STATES` -> "/arm_rear/joint_states"; `ROOT` is the
    single arm's (root namespace)."""

    def __init__(self, namespace: str = ""):
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        for name in ARM_TOPIC_NAMES:
            setattr(self, name, arm_topic(self.namespace, globals()[name]))

    def __repr__(self) -> str:
        return f"ArmTopics({self.namespace!r})"


ROOT = ArmTopics("")  # the single arm's topics, absolute: ROOT.HAND_IMAGE == "/hand_camera/image_raw"
# the frames the arms share: not prefixed per arm
ROBOT_FRAMES = (ODOM, BASE_LINK, SCENE_CAMERA_LINK, SCENE_CAMERA_OPTICAL)
ALL_FRAMES = (
    ODOM,
    BASE_LINK,
    ARM_BASE_LINK,
    HAND_CAMERA_LINK,
    HAND_CAMERA_OPTICAL,
    NOZZLE_LINK,
    SCENE_CAMERA_LINK,
    SCENE_CAMERA_OPTICAL,
)
