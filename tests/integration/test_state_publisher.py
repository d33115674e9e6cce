"""The state publisher (spray_description) beside the simulator, as processes: /tf_static with the robot's fixed
joints, /tf with the arm's joints for each joint state (its stamp) and the simulator's odom -> base_link, their
values against independent references (the arm model's forward kinematics, robot.yaml's mounts, the simulator's
truth pose), the stock tf2_msgs type hash on the wire, and /robot_description for a late-joining transient-local
subscriber.

Run: scripts/run.sh python -m pytest tests/integration/test_state_publisher.py -q
"""

import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS, ArmModel
from spray_core.robot import RobotGeometry
from spray_core.ros import qos, topics
from spray_core.ros.conversions import stamp_to_ns
from spray_core.ros.process import child_env, stop_process
from tf2_msgs.msg import TFMessage

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "src" / "spray_sim" / "config" / "sim.yaml"
SP_YAML = ROOT / "src" / "spray_description" / "config" / "state_publisher.yaml"
STOCK_TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
ARM_LINKS = ("waist_link", "upper_arm_link", "forearm_link", "wrist_link", "wrist_roll_link")


def matrix(t) -> np.ndarray:
    """4x4 of a geometry_msgs/Transform (the quaternion to a rotation by the standard formula)."""
    x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return tf.make_transform(R, [t.translation.x, t.translation.y, t.translation.z])


def pose_matrix(p) -> np.ndarray:
    class _T:  # a Pose read as a Transform
        translation, rotation = p.position, p.orientation

    return matrix(_T)


class Probe(Node):
    def __init__(self, context):
        super().__init__("state_publisher_test_probe", context=context)
        self.msgs = defaultdict(list)
        for msg_type, topic, profile in (
            (TFMessage, topics.TF, qos.AUDIT_QOS),
            (TFMessage, topics.TF_STATIC, qos.TF_STATIC_QOS),
            (JointState, topics.ROOT.JOINT_STATES, qos.AUDIT_QOS),
            (PoseStamped, topics.truth_topic("base_pose"), qos.AUDIT_QOS),
            (DiagnosticArray, topics.DIAGNOSTICS, qos.EVENT_QOS),
        ):
            self.create_subscription(msg_type, topic, lambda m, t=topic: self.msgs[t].append(m), profile)


def spin_until(executor, done, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if done():
            return True
    return False


@pytest.fixture(scope="module")
def run(module_ros_domain):
    domain = module_ros_domain
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    probe = Probe(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    env = child_env(domain_id=domain)
    sp_cmd = [
        sys.executable,
        "-m",
        "spray_description.state_publisher_node",
        "--ros-args",
        "--params-file",
        str(SP_YAML),
    ]
    sim_cmd = [sys.executable, "-m", "spray_sim.sim_node", "--ros-args", "--params-file", str(SIM_YAML)]
    for p in ("mode:=lockstep", 'lockstep_ack_topics:=[""]', "num_leaves:=2", "max_sim_time:=1.5"):
        sim_cmd += ["-p", p]
    # the first frame only once both subscribers are seen (a loaded machine's discovery can outlast this short run)
    sim_cmd += [
        "-p",
        "publish_scene_camera:=false",
        "-p",
        "startup_wait_for_nodes:=[state_publisher,state_publisher_test_probe]",
    ]
    procs = {}
    out = {}
    try:
        procs["sp"] = subprocess.Popen(sp_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        # the static transforms first (transient local: they would come late too, but then the sim must wait)
        assert spin_until(executor, lambda: probe.msgs[topics.TF_STATIC], 30.0), "no /tf_static"
        # let the state publisher's /joint_states subscription match before the simulator's first message
        spin_until(executor, lambda: False, 1.0)
        procs["sim"] = subprocess.Popen(sim_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

        def odom_seen():
            return any(t.child_frame_id == topics.BASE_LINK for m in probe.msgs[topics.TF] for t in m.transforms)

        spin_until(executor, odom_seen, 30.0)
        infos = probe.get_publishers_info_by_topic(topics.TF)  # while both publish
        out["tf_hashes"] = {str(i.topic_type_hash) for i in infos}
        out["tf_publishers"] = {i.node_name for i in infos}
        spin_until(executor, lambda: procs["sim"].poll() is not None, 60.0)
        spin_until(executor, lambda: False, 1.0)  # drain
        out["sim_code"] = procs["sim"].poll()
        out["msgs"] = {k: list(v) for k, v in probe.msgs.items()}  # the run's, before the test's own input
        # bad input: a joint state whose names and positions disagree is refused with an ERROR on /diagnostics
        bad_pub = probe.create_publisher(JointState, topics.ROOT.JOINT_STATES, qos.SENSOR_QOS)
        spin_until(executor, lambda: False, 0.5)  # matched

        def refused():
            bad_pub.publish(JointState(name=list(ACTIVE_JOINTS), position=[0.1]))
            return any(
                st.level == DiagnosticStatus.ERROR and "joint state rejected" in st.message
                for arr in probe.msgs[topics.DIAGNOSTICS]
                for st in arr.status
                if st.name.startswith("state_publisher")
            )

        out["refused"] = spin_until(executor, refused, 10.0)
        # a late joiner: the description and the static transforms are still there for it
        late = Node("late_joiner", context=context)
        got = defaultdict(list)
        late.create_subscription(String, topics.ROBOT_DESCRIPTION, got["desc"].append, qos.LATCHED_QOS)
        late.create_subscription(TFMessage, topics.TF_STATIC, got["static"].append, qos.TF_STATIC_QOS)
        executor.add_node(late)
        spin_until(executor, lambda: got["desc"] and got["static"], 15.0)
        out["late"] = got
        out["sp_alive"] = procs["sp"].poll() is None
    finally:
        outputs = {}
        for name, proc in procs.items():
            out[f"{name}_exit"] = stop_process(proc, timeout=5.0)
            outputs[name] = proc.stdout.read()
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=context)
    out["outputs"] = outputs
    return out


def static_edges(msg: TFMessage) -> dict:
    return {t.child_frame_id: (t.header.frame_id, matrix(t.transform)) for t in msg.transforms}


def test_processes_ran_and_publish_the_stock_tf_type(run):
    assert run["sim_code"] == 0, run["outputs"].get("sim")
    assert run["sp_alive"], run["outputs"].get("sp")
    # stopped by SIGTERM like every node: its spin loop ends, exit 0, no traceback
    assert run["sp_exit"] == 0 and "Traceback" not in run["outputs"]["sp"], run["outputs"]["sp"]
    assert run["tf_hashes"] == {STOCK_TF_MESSAGE_HASH}
    assert {"state_publisher", "simulator"} <= run["tf_publishers"]


def test_tf_static_holds_the_fixed_joints_with_robot_yamls_mounts(run):
    (msg,) = run["msgs"][topics.TF_STATIC]
    edges = static_edges(msg)
    assert {c: p for c, (p, _) in edges.items()} == {
        topics.ARM_BASE_LINK: topics.BASE_LINK,
        "tool_flange": "wrist_roll_link",
        topics.NOZZLE_LINK: "tool_flange",
        topics.HAND_CAMERA_LINK: "tool_flange",
        topics.HAND_CAMERA_OPTICAL: topics.HAND_CAMERA_LINK,
        topics.SCENE_CAMERA_LINK: topics.BASE_LINK,
        topics.SCENE_CAMERA_OPTICAL: topics.SCENE_CAMERA_LINK,
    }
    geometry = RobotGeometry.load()
    assert np.allclose(edges[topics.ARM_BASE_LINK][1], geometry.base_from_arm, atol=1e-9)
    scene = edges[topics.SCENE_CAMERA_LINK][1] @ edges[topics.SCENE_CAMERA_OPTICAL][1]
    assert np.allclose(scene, geometry.base_from_scene_camera, atol=1e-9)


def test_tf_carries_the_arm_for_each_joint_state_with_its_stamp(run):
    msgs = run["msgs"]
    static = static_edges(msgs[topics.TF_STATIC][0])
    joints = {stamp_to_ns(m.header.stamp): np.array(m.position) for m in msgs[topics.ROOT.JOINT_STATES]}
    arm = [m for m in msgs[topics.TF] if m.transforms and m.transforms[0].child_frame_id != topics.BASE_LINK]
    assert len(joints) > 100 and len(arm) > 20, (len(joints), len(arm))
    model = ArmModel()
    base_from_arm = RobotGeometry.load().base_from_arm
    for m in arm[:: max(1, len(arm) // 40)]:
        stamps = {stamp_to_ns(t.header.stamp) for t in m.transforms}
        assert len(stamps) == 1 and stamps <= set(joints), stamps  # stamped with a joint state's stamp
        edges = dict(static)
        edges.update(static_edges(m))
        assert {t.child_frame_id for t in m.transforms} == set(ARM_LINKS)
        q = joints[stamps.pop()]
        for frame in (topics.HAND_CAMERA_OPTICAL, topics.NOZZLE_LINK):
            T, at = np.eye(4), frame
            while at != topics.BASE_LINK:
                parent, T_parent = edges[at]
                T, at = T_parent @ T, parent
            R, p = model.frame_pose(q, frame)
            assert np.allclose(T, base_from_arm @ tf.make_transform(R, p), atol=1e-9), (frame, q)
    assert tuple(msgs[topics.ROOT.JOINT_STATES][0].name) == ACTIVE_JOINTS


def test_tf_carries_odom_to_base_link_from_the_simulator(run):
    msgs = run["msgs"]
    odom = {
        stamp_to_ns(t.header.stamp): matrix(t.transform)
        for m in msgs[topics.TF]
        for t in m.transforms
        if (t.header.frame_id, t.child_frame_id) == (topics.ODOM, topics.BASE_LINK)
    }
    joint_stamps = {stamp_to_ns(m.header.stamp) for m in msgs[topics.ROOT.JOINT_STATES]}
    assert set(odom) == joint_stamps  # with every joint state, its stamp
    truth = {stamp_to_ns(m.header.stamp): pose_matrix(m.pose) for m in msgs[topics.truth_topic("base_pose")]}
    common = sorted(set(odom) & set(truth))
    assert len(common) >= 5, len(common)
    for s in common:
        assert np.allclose(odom[s], truth[s], atol=1e-9)
    xs = [odom[s][0, 3] for s in sorted(odom)]
    assert xs[-1] > xs[0]  # the platform drives along +x


def test_a_bad_joint_state_is_refused_on_diagnostics(run):
    assert run["refused"], "no ERROR 'joint state rejected' from the state publisher on /diagnostics"
    assert "joint state has 4 names but 1 positions" in run["outputs"]["sp"]  # and logged


def test_a_late_joiner_gets_the_robot_description_and_the_static_transforms(run):
    late = run["late"]
    assert late["desc"], "no /robot_description for a late-joining transient-local subscriber"
    urdf = late["desc"][-1].data
    assert urdf.startswith("<?xml") and '<robot name="spray_robot">' in urdf
    for frame in topics.ALL_FRAMES:
        if frame != topics.ODOM:
            assert f'<link name="{frame}"' in urdf, frame
    assert late["static"] and len(late["static"][-1].transforms) == 7
