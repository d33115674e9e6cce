"""spray_sim.truth_messages: the simulator's outgoing messages from plain simulation state (no node), the
/sim/truth/events log, and the /diagnostics status text and values.

Run: scripts/run.sh python -m pytest tests/unit/test_sim_truth_messages.py -q
"""

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import topics
from spray_sim import truth_messages as tm
from spray_sim.nozzle import NozzleValve
from spray_sim.pacing import PacingStats
from spray_sim.scenario import load_scenario
from spray_sim.simulation import SimConfig, Simulation

STAMP = Time(sec=3, nanosec=5)


@pytest.fixture(scope="module")
def sim():
    sc = load_scenario(None, seed=0, overrides={"soil": {"tile_size": 512}, "row": {"num_leaves": 3}})
    return Simulation(sc, SimConfig(publish_scene_camera=False))


def test_quaternion_of_rotations():
    assert tm.quaternion(np.eye(3)) == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert tm.quaternion(tf.rot_z(math.pi / 2)) == pytest.approx(
        (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    )
    assert tm.quaternion(tf.rot_x(-0.4)) == pytest.approx((math.sin(-0.2), 0.0, 0.0, math.cos(-0.2)))


def test_truth_messages_in_publishing_order(sim):
    out = tm.truth_messages(sim, STAMP)
    keys = [k for k, _ in out]
    spray = sim.spray()
    expected = ["base_pose", "base_twist", "nozzle", "spray_target", "nozzle_height"]
    expected += ["spray_spot"] if spray.valid else []
    assert keys == expected + ["spray_error", "joint_states"]
    msgs = dict(out)
    assert msgs["base_pose"].header.frame_id == topics.ODOM and msgs["base_pose"].header.stamp == STAMP
    assert msgs["base_twist"].header.frame_id == topics.BASE_LINK
    assert msgs["base_pose"].pose.position.x == pytest.approx(sim.world_from_base()[0, 3])
    assert msgs["nozzle"].point.z == pytest.approx(spray.nozzle_position[2])
    assert msgs["nozzle_height"].data == pytest.approx(spray.nozzle_height)
    assert msgs["spray_error"].vector.y == pytest.approx(spray.relative_distance)
    js = msgs["joint_states"]
    assert list(js.name) == list(ACTIVE_JOINTS) and list(js.position) == pytest.approx(sim.arm.q)


def test_joint_state_and_camera_messages(sim):
    js = tm.joint_state(*sim.joint_state(), STAMP)
    assert list(js.name) == list(ACTIVE_JOINTS) and js.header.stamp == STAMP and len(js.velocity) == 4
    img = np.zeros((sim.scenario.hand.camera.height, sim.scenario.hand.camera.width, 3), np.uint8)
    info, msg = tm.camera_messages(sim, "hand", img, STAMP)
    assert info.header.frame_id == msg.header.frame_id == topics.HAND_CAMERA_OPTICAL
    assert (info.width, info.height) == (msg.width, msg.height) and msg.encoding == "rgb8"
    assert info.header.stamp == msg.header.stamp == STAMP


def test_leaf_and_hand_feature_markers(sim):
    arr = tm.leaf_markers(sim.leaves, STAMP)
    assert [m.ns for m in arr.markers] == ["leaves", "leaf_outlines"] * len(sim.leaves)
    leaf = sim.leaves[0]
    m, outline = arr.markers[:2]
    assert m.id == leaf.leaf_id and m.scale.x == pytest.approx(leaf.diameter)
    assert m.text.startswith(f"id={leaf.leaf_id} d=")
    assert outline.points[0] == outline.points[-1]  # closed
    feats = tm.hand_feature_markers(sim.hand_features_truth(), STAMP)
    assert feats.markers[0].action == feats.markers[0].DELETEALL
    assert feats.markers[0].header.frame_id == topics.HAND_CAMERA_OPTICAL


def test_event_log_in_time_order_each_event_once():
    log = tm.EventLog()
    valve = NozzleValve(0.05)
    arm_events = [("watchdog", 300), ("rest", 500)]
    valve.command(True, 100)
    valve.update(100)
    valve.command(False, 400)
    valve.update(400)
    items = log.new_events(arm_events, valve.changes)
    assert [(t, kind) for t, kind, _, _ in items] == [
        (100, "nozzle_open"),
        (300, "arm_watchdog"),
        (400, "nozzle_closed"),
        (500, "arm_rest"),
    ]
    assert items[2][2] == "nozzle closed (command)"
    assert items[2][3] == {"cause": "command", "last_command_s": f"{100 * 1e-9:.6f}"}
    assert items[1][2] == tm.ARM_EVENT_TEXTS["watchdog"]
    assert log.new_events(arm_events, valve.changes) == []
    arm_events.append(("halt", 600))
    assert [kind for _, kind, _, _ in log.new_events(arm_events, valve.changes)] == ["arm_halt"]


def test_event_message():
    msg = tm.event_message(
        1_500_000_000,
        STAMP,
        "nozzle_closed",
        "nozzle closed (deadman)",
        {"cause": "deadman", "last_command_s": ""},
        "/simulator",
    )
    assert msg.header.stamp == STAMP and msg.header.frame_id == "nozzle_closed"
    (status,) = msg.status
    assert status.name == "simulator: nozzle_closed" and status.hardware_id == "/simulator"
    assert [(kv.key, kv.value) for kv in status.values] == [
        ("sim_time", "1.500000"),
        ("cause", "deadman"),
        ("last_command_s", ""),
    ]


def test_running_status_says_what_happened_since_the_last_one():
    stats = PacingStats()
    seen = {"stalls": 0, "dropped": 0}
    assert tm.running_status(stats, seen)[:2] == ("ok", "running")
    stats.dropped["scene"] += 2
    level, message, seen = tm.running_status(stats, seen)
    assert level == "warn" and "dropped" in message and seen == {"stalls": 0, "dropped": 2, "stale": 0}
    assert tm.running_status(stats, seen)[0] == "ok"  # nothing new
    stats.stalls += 1
    stats.dropped["hand"] += 1
    level, message, seen = tm.running_status(stats, seen)
    assert level == "error" and "stalled" in message and seen == {"stalls": 1, "dropped": 3, "stale": 0}
    level, message, seen = tm.running_status(stats, seen, stale_commands=1)
    assert level == "error" and "stale" in message and seen["stale"] == 1
    assert tm.running_status(stats, seen, stale_commands=1)[0] == "ok"


def test_status_values(sim):
    stats = {
        "frames": 3,
        "scene_frames": 1,
        "lockstep_timeouts": 0,
        "lockstep_halts": 0,
        "commands": 3,
        "rejected_commands": 1,
        "late_commands": 0,
        "ack_wait_s": 0.5,
        "compute_s": 1.0,
        "publish_s": 0.25,
    }
    values = tm.status_values("realtime", sim, stats, NozzleValve(0.05), PacingStats(), [0.01, 0.03], [], 2.0)
    assert list(values)[:6] == [
        "mode",
        "sim_time",
        "real_time_factor",
        "hand_frames",
        "scene_frames",
        "lockstep_timeouts",
    ]
    assert values["mode"] == "realtime" and values["hand_frames"] == 3 and values["rejected_commands"] == 1
    assert values["command_age_ms_median"] == pytest.approx(20.0)
    assert math.isnan(values["command_receive_delay_ms_p99"])
    assert values["ack_wait_fraction"] == 0.25 and values["publish_fraction"] == 0.125
    assert math.isnan(
        tm.status_values("lockstep", sim, stats, NozzleValve(0.05), PacingStats(), [], [], 0.0)["real_time_factor"]
    )
