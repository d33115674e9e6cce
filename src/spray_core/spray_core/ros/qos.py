"""QoS profiles of the spray stack: the one place for them (docs/ARCHITECTURE.md, Topics).

SENSOR_QOS keeps `qos_profile_sensor_data`'s history and depth (keep last 5) but is RELIABLE: the
lockstep simulator must not lose a frame. A reliable publisher still serves best-effort subscribers
(visualization tools); a best-effort publisher would NOT match a reliable subscriber, so publishers and
subscribers of the stack both use SENSOR_QOS.
"""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

# Images, camera infos, joint states.
SENSOR_QOS = QoSProfile(
    history=qos_profile_sensor_data.history,
    depth=qos_profile_sensor_data.depth,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Features, crops, platform velocity, twist and joint-velocity commands, nozzle, /clock.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# The control chain's own inputs (the hand image at the moment extractor, the features at the planner, the twist at
# the driver): reliable like their publishers, but only the newest sample is kept, so after a stall the chain goes
# to the newest frame instead of working through a queue of frames the arm has left. Lockstep loses nothing by
# it: the simulator sends the next frame only once this one is answered.
LATEST_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Event streams where every message must arrive, bursts included: /diagnostics and the task-state audit trail.
EVENT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Last value for late joiners: /planner/path, static descriptions.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Ground truth of the simulator (/sim/truth/...): reliable, like commands.
TRUTH_QOS = COMMAND_QOS

# Observers that must see every message but are no lockstep ack (the evaluator, test probes): COMMAND_QOS with a
# deep history, so an executor that falls behind for a moment on a busy machine loses nothing (the DDS reader
# queue holds the backlog; history does not affect compatibility with the same publishers).
AUDIT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
CLOCK_QOS = COMMAND_QOS

# /tf and /tf_static as tf2_ros's broadcasters offer them (DynamicBroadcasterQoS: depth 100; StaticBroadcasterQoS:
# transient local, depth 1), so stock listeners, RViz and Foxglove match them.
TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
TF_STATIC_QOS = LATCHED_QOS

# /planner/path: reliable, depth 1, and latched so a viewer that joins late still gets the current path.
PATH_QOS = LATCHED_QOS
