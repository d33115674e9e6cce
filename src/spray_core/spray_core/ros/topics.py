"""Topic and frame names of the spray stack: the one place for them (docs/ARCHITECTURE.md, Topics and Frames).

Every name is absolute, so a node's namespace does not move it; remap with `--ros-args -r old:=new`.
"""

# Clock (lockstep simulator) ------------------------------------------------------------------------
CLOCK = "/clock"  # rosgraph_msgs/Clock

# Cameras (simulator or hardware) -------------------------------------------------------------------
HAND_IMAGE = "/hand_camera/image_raw"  # sensor_msgs/Image, rgb8 640x480
HAND_INFO = "/hand_camera/camera_info"  # sensor_msgs/CameraInfo
SCENE_IMAGE = "/scene_camera/image_raw"  # sensor_msgs/Image, rgb8 1296x966
SCENE_INFO = "/scene_camera/camera_info"  # sensor_msgs/CameraInfo

# Arm state -----------------------------------------------------------------------------------------
JOINT_STATES = "/joint_states"  # sensor_msgs/JointState, >= 100 Hz

# Perception ----------------------------------------------------------------------------------------
FEATURES = "/perception/features"  # spray_interfaces/MomentFeatures
CROPS = "/perception/crops"  # spray_interfaces/CropArray, frame base_link
# geometry_msgs/TwistWithCovarianceStamped, frame base_link: platform velocity over the ground
PLATFORM_VELOCITY = "/perception/platform_velocity"

# Commands ------------------------------------------------------------------------------------------
# geometry_msgs/TwistStamped, frame hand_camera_optical, stamp = the image it answers
TWIST_CMD = "/servo/twist_cmd"
JOINT_VELOCITY_CMD = "/arm/joint_velocity_cmd"  # sensor_msgs/JointState (names + velocity)
DRIVER_STATUS = "/arm/driver_status"  # diagnostic_msgs/DiagnosticStatus: OK, DECELERATING_*, HALTED, STALE
NOZZLE = "/spray/nozzle"  # std_msgs/Bool

# Planner outputs -----------------------------------------------------------------------------------
PATH = "/planner/path"  # nav_msgs/Path
IMAGE_WAYPOINTS = "/planner/image_waypoints"  # geometry_msgs/PolygonStamped: (u, v, s3) px per planned step
TASK_STATE = "/planner/task_state"  # spray_interfaces/SprayTaskState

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
    ROBOT_DESCRIPTION,
    TF,
    TF_STATIC,
    DIAGNOSTICS,
)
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
