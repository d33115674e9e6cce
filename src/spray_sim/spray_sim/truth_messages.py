"""The simulator's outgoing messages, built from plain simulation state (message classes, no Node): joint states,
odom -> base_link on /tf (the simulator is the odometry source), camera frames, the ground truth under /sim/truth/
(see the package README), the arm's and the valve's events (/sim/truth/events), and the text and values of the
simulator's /diagnostics status."""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from visualization_msgs.msg import Marker, MarkerArray

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import topics  # names only, no rclpy
from spray_core.ros.conversions import array_to_image, camera_to_camera_info, transform_stamped
from spray_core.transforms import quaternion_of as quaternion  # tm.quaternion: one implementation
from tf2_msgs.msg import TFMessage

from .commands import percentile_ms

ARM_EVENT_TEXTS = {
    "watchdog": "arm stopped by its watchdog (no command for command_timeout)",
    "halt": "arm halted by the simulator (lockstep timeout)",
    "rest": "arm at rest",
}


def set_pose(pose, T: np.ndarray) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    o = pose.orientation
    o.x, o.y, o.z, o.w = quaternion(T[:3, :3])


def point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def joint_state(names, q, qd, stamp) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in q]
    msg.velocity = [float(v) for v in qd]
    return msg


def odom_transform(sim, stamp) -> TFMessage:
    """/tf odom -> base_link: the simulated robot's odometry (its platform pose, jolts included; a real robot's
    odometry publishes the same transform), stamped like the joint states it goes out with."""
    return TFMessage(transforms=[transform_stamped(sim.world_from_base(), topics.ODOM, topics.BASE_LINK, stamp)])


def camera_messages(sim, which: str, img, stamp, hand_encoding: str = "rgb8", arm: int = 0):
    """(camera_info, image) of a frame of the "hand" or "scene" camera (the hand camera's in `hand_encoding`;
    the scene camera's rgb8); a hand camera's frame with its arm's prefix (several arms)."""
    prefix = f"{sim.arms[arm].name}/" if sim.arms[arm].name else ""
    frame = topics.arm_frame(prefix, topics.HAND_CAMERA_OPTICAL) if which == "hand" else topics.SCENE_CAMERA_OPTICAL
    msg = array_to_image(img, hand_encoding if which == "hand" else "rgb8", stamp=stamp, frame_id=frame)
    cfg = sim.scenario.hand if which == "hand" else sim.scenario.scene
    return camera_to_camera_info(cfg.camera, stamp=stamp, frame_id=frame, lens=cfg.lens), msg


def hand_feature_markers(features, stamp) -> MarkerArray:
    """/sim/truth/hand_features of the leaves in the hand image (`Simulation.hand_features_truth`)."""
    arr = MarkerArray()
    clear = Marker(action=Marker.DELETEALL, ns="hand_features")
    clear.header.stamp = stamp
    clear.header.frame_id = topics.HAND_CAMERA_OPTICAL
    arr.markers.append(clear)
    for f in features:
        m = Marker(ns="hand_features", id=int(f.leaf_id), type=Marker.SPHERE, action=Marker.ADD)
        m.header = clear.header
        m.pose.position = Point(x=f.features.xg, y=f.features.yg, z=f.features.size)
        m.pose.orientation.z = math.sin(f.features.orientation / 2.0)
        m.pose.orientation.w = math.cos(f.features.orientation / 2.0)
        m.scale.x, m.scale.y = float(f.features.area), float(f.depth)
        m.scale.z = 1.0 if f.fully_visible else 0.0
        m.text = f"leaf {f.leaf_id}"
        arr.markers.append(m)
    return arr


ARM_TRUTH = ("nozzle", "spray_target", "nozzle_height", "spray_spot", "spray_error", "joint_states")


def truth_messages(sim, stamp, arm: int | None = 0) -> list[tuple[str, object]]:
    """(truth topic key, message) of the simulation's present, in publishing order: base pose and twist, nozzle,
    spray target, nozzle height, spray spot (when there is one), spray error, true joint states. `arm`: whose
    nozzle and joints (ARM_TRUTH); a further arm's come without the platform's (arm > 0)."""
    odom = topics.ODOM
    out = []
    if arm:
        return _arm_truth(sim, stamp, arm, out)
    pose = PoseStamped()
    pose.header.stamp, pose.header.frame_id = stamp, odom
    set_pose(pose.pose, sim.world_from_base())
    out.append(("base_pose", pose))
    lin, ang = sim.platform_twist()
    tw = TwistStamped()
    tw.header.stamp, tw.header.frame_id = stamp, topics.BASE_LINK
    tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(v) for v in lin)
    tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = (float(v) for v in ang)
    out.append(("base_twist", tw))
    return _arm_truth(sim, stamp, 0, out)


def _arm_truth(sim, stamp, arm: int, out: list) -> list[tuple[str, object]]:
    odom = topics.ODOM
    spray = sim.spray(arm)
    target = sim.leaves[spray.leaf_id].leaf.position
    for key, p in (("nozzle", spray.nozzle_position), ("spray_target", target)):
        msg = PointStamped(point=point(p))
        msg.header.stamp, msg.header.frame_id = stamp, odom
        out.append((key, msg))
    out.append(("nozzle_height", Float64(data=float(spray.nozzle_height))))
    if spray.valid:
        msg = PointStamped(point=point(spray.spot))
        msg.header.stamp, msg.header.frame_id = stamp, odom
        out.append(("spray_spot", msg))
    err = Vector3Stamped()
    err.header.stamp, err.header.frame_id = stamp, odom
    err.vector.x = float(spray.distance)
    err.vector.y = float(spray.relative_distance)
    err.vector.z = float(spray.relative_height_error)
    out.append(("spray_error", err))
    dyn = sim.arms[arm].dynamics
    out.append(("joint_states", joint_state(ACTIVE_JOINTS, dyn.q, dyn.qd, stamp)))
    return out


def leaf_markers(leaves, stamp) -> MarkerArray:
    """/sim/truth/leaves: each leaf's pose and size (ns leaves) and its true outline (ns leaf_outlines)."""
    arr = MarkerArray()
    for lf in leaves:
        m = Marker(ns="leaves", id=lf.leaf_id, type=Marker.CYLINDER, action=Marker.ADD)
        m.header.stamp, m.header.frame_id = stamp, topics.ODOM
        set_pose(m.pose, lf.leaf.pose)
        m.scale.x = m.scale.y = float(lf.diameter)
        m.scale.z = 0.001
        m.color.g, m.color.a = 0.8, 1.0
        m.text = f"id={lf.leaf_id} d={lf.diameter:.5f} h1={lf.canopy_height:.5f} h={lf.desired_nozzle_height:.5f}"
        arr.markers.append(m)
        o = Marker(ns="leaf_outlines", id=lf.leaf_id, type=Marker.LINE_STRIP, action=Marker.ADD)
        o.header = m.header
        o.pose.orientation.w = 1.0
        o.scale.x = 0.001
        o.color.g, o.color.a = 1.0, 1.0
        poly = lf.leaf.world_polygon()
        o.points = [point(v) for v in np.vstack([poly, poly[:1]])]
        arr.markers.append(o)
    return arr


class EventLog:
    """What the arm (`ArmDynamics.events`) and the valve (`NozzleValve.changes`) did since the last call, as
    (t_ns, kind, text, values) in time order: one /sim/truth/events message each (`event_message`)."""

    def __init__(self):
        self.sent = {"arm": 0, "valve": 0}

    def new_events(self, arm_events, valve_changes) -> list[tuple[int, str, str, dict]]:
        arm_new, valve_new = arm_events[self.sent["arm"] :], valve_changes[self.sent["valve"] :]
        self.sent = {"arm": len(arm_events), "valve": len(valve_changes)}
        items = [(t, f"arm_{kind}", ARM_EVENT_TEXTS[kind], {}) for kind, t in arm_new]
        # a closing says when the last command that kept the valve open took effect (the fault figures' start)
        items += [
            (
                t,
                "nozzle_open" if is_open else "nozzle_closed",
                f"nozzle {'opened' if is_open else 'closed'} ({why})",
                {"cause": why, "last_command_s": "" if last is None else f"{last * 1e-9:.6f}"},
            )
            for t, is_open, why, last in valve_new
        ]
        return sorted(items, key=lambda item: item[0])


def event_message(t_ns: int, stamp, kind: str, text: str, values: dict, hardware_id: str) -> DiagnosticArray:
    """One /sim/truth/events message: a DiagnosticArray stamped with the event's time, frame_id = its kind."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.header.frame_id = kind
    status = DiagnosticStatus(
        level=DiagnosticStatus.OK, name=f"simulator: {kind}", message=text, hardware_id=hardware_id
    )
    status.values = [KeyValue(key="sim_time", value=f"{t_ns * 1e-9:.6f}")]
    status.values += [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    msg.status = [status]
    return msg


def running_status(pacing, seen: dict, stale_commands: int = 0) -> tuple[str, str, dict]:
    """(level, message, counts seen) of a periodic status: an error when the simulator stalled or the arm got a
    stale command (executed or refused: the controller answered a frame too old) since the last one, a warning
    when it dropped camera frames (`pacing`: `pacing.PacingStats`)."""
    dropped = pacing.dropped["hand"] + pacing.dropped["scene"]
    level, message = "ok", "running"
    if pacing.stalls > seen["stalls"]:
        level, message = "error", "running: the simulator stalled (see the realtime status)"
    elif stale_commands > seen.get("stale", 0):
        level, message = "error", "running: the arm got stale commands (see stale_commands, stale_commands_refused)"
    elif dropped > seen["dropped"]:
        level, message = "warn", "running: camera frames dropped (the simulator could not keep up)"
    return level, message, {"stalls": pacing.stalls, "dropped": dropped, "stale": stale_commands}


def status_values(
    mode: str, sim, stats: dict, valve, pacing, command_ages, receive_delays, wall_elapsed: float
) -> dict:
    """The values of the simulator's /diagnostics status (`stats`: the node's counters; `pacing`:
    `pacing.PacingStats`; ages and delays in s, realtime)."""
    rtf = sim.t / wall_elapsed if wall_elapsed > 0 else float("nan")
    dyn = [a.dynamics for a in sim.arms]  # several arms: their counts summed (the safety figures of the robot)
    return dict(
        mode=mode,
        sim_time=sim.t,
        real_time_factor=rtf,
        hand_frames=stats["frames"],
        scene_frames=stats["scene_frames"],
        lockstep_timeouts=stats["lockstep_timeouts"],
        commands=stats["commands"],
        rejected_commands=stats["rejected_commands"],
        late_commands=stats["late_commands"],
        arms=len(dyn),
        arm_watchdog_stops=sum(d.timeouts for d in dyn),
        nozzle_deadman_closures=sum(v.deadman_closures for v in (valve if isinstance(valve, list) else [valve])),
        joint_limit_hits=sum(d.limit_hits for d in dyn),
        render_ms_hand=sim.render_cost_ms("hand"),
        render_ms_scene=sim.render_cost_ms("scene"),
        platform_x=float(sim.platform.profile.distance(sim.t)),
        lockstep_halts=stats["lockstep_halts"],
        stale_commands=sum(d.stale_commands for d in dyn),
        stale_commands_refused=sum(d.stale_refused for d in dyn),
        stale_command_age_ms_max=max((a for d in dyn for a in d.stale_ages), default=0.0) * 1e3,
        stale_command_ages_ms=" ".join(f"{a * 1e3:.0f}" for d in dyn for a in d.stale_ages[:20]),
        hand_frames_dropped=pacing.dropped["hand"],
        scene_frames_dropped=pacing.dropped["scene"],
        joint_states_dropped=pacing.dropped["joint_state"],
        stalls=pacing.stalls,
        longest_stall_ms=pacing.longest_stall_ns * 1e-6,
        max_behind_ms=pacing.max_behind_ns * 1e-6,
        command_age_ms_median=percentile_ms(command_ages, 50),
        command_age_ms_p99=percentile_ms(command_ages, 99),
        # sent -> received by this process (its own scheduling delay; no part of the control stack's latency)
        command_receive_delay_ms_p99=percentile_ms(receive_delays, 99),
        command_receive_delay_ms_max=percentile_ms(receive_delays, 100),
        ack_wait_fraction=stats["ack_wait_s"] / max(wall_elapsed, 1e-9),
        compute_fraction=stats["compute_s"] / max(wall_elapsed, 1e-9),
        publish_fraction=stats["publish_s"] / max(wall_elapsed, 1e-9),
    )
