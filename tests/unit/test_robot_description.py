"""spray_description: the robot's URDF (the arm's on base_link with robot.yaml's mounts), its kinematic tree and
the transforms the state publisher sends on /tf_static and /tf. The references are independent of the tree code:
the arm model's forward kinematics (Pinocchio on spray_arm.urdf), robot.yaml's mounts (RobotGeometry) and the
simulator's camera and nozzle poses.

Run: scripts/run.sh python -m pytest tests/unit/test_robot_description.py -q
"""

import math

import numpy as np
import pytest
from spray_description.kinematic_tree import KinematicTree
from spray_description.robot_description import compose_urdf, joint_positions, load_robot_urdf

from spray_core import transforms as tf
from spray_core.arm_model import ACTIVE_JOINTS, PASSIVE_JOINT, Q_MAX, Q_MIN, URDF_PATH, ArmModel
from spray_core.config import describe, from_values, params_file_values
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.ros import topics
from spray_core.ros.conversions import stamp_to_ns, transform_stamped
from spray_description.config import StatePublisherConfig
from spray_launch.cli import DEFAULT_GRAPH, find_graph
from spray_launch.graph import build_graph, load_graph_file, resolve_params_file
from spray_sim.scenario import load_scenario
from spray_sim.simulation import SimConfig, Simulation


@pytest.fixture(scope="module")
def tree():
    return KinematicTree.from_urdf(load_robot_urdf())


@pytest.fixture(scope="module")
def model():
    return ArmModel()


@pytest.fixture(scope="module")
def sim():
    sc = load_scenario(None, seed=0, overrides={"soil": {"tile_size": 512}, "row": {"num_leaves": 3}})
    return Simulation(sc, SimConfig(publish_scene_camera=False))


def edges_of(tree, q):
    """{child: (parent, T)} of what the node publishes for the active joints q (only their names, as the
    simulator's /joint_states)."""
    positions = joint_positions(ACTIVE_JOINTS, q, set(tree.movable_joints))
    return {c: (p, T) for p, c, T in tree.fixed_transforms() + tree.moving_transforms(positions)}


def lookup(edges, frame, root=topics.BASE_LINK):
    """root <- frame by walking the published edges up from `frame` (what a tf listener does)."""
    T = np.eye(4)
    while frame != root:
        parent, T_parent = edges[frame]
        T = T_parent @ T
        frame = parent
    return T


def random_q(rng):
    return rng.uniform(Q_MIN, Q_MAX)


def test_every_frame_below_base_link_is_in_the_tree(tree):
    assert tree.root == topics.BASE_LINK
    for frame in topics.ALL_FRAMES:
        if frame != topics.ODOM:
            assert frame in tree.links, frame
    assert set(tree.movable_joints) == {*ACTIVE_JOINTS, PASSIVE_JOINT}


def test_tf_chain_matches_the_arm_model_at_random_joints(tree, model):
    rng = np.random.default_rng(7)
    base_from_arm = RobotGeometry.load().base_from_arm
    for _ in range(50):
        q = random_q(rng)
        edges = edges_of(tree, q)
        assert np.allclose(lookup(edges, topics.ARM_BASE_LINK), base_from_arm, atol=1e-12)
        for frame in (topics.HAND_CAMERA_OPTICAL, topics.HAND_CAMERA_LINK, topics.NOZZLE_LINK, "tool_flange"):
            R, p = model.frame_pose(q, frame)
            expected = base_from_arm @ tf.make_transform(R, p)
            assert np.allclose(lookup(edges, frame), expected, atol=1e-10), (frame, q)


def test_tf_chain_matches_the_simulators_poses(tree, sim):
    """odom -> frame from the simulator's /tf (odom -> base_link) and the state publisher's transforms equals the
    simulator's own camera and nozzle poses (those it renders and scores with)."""
    rng = np.random.default_rng(11)
    for t in (0.0, 1.3, 4.7):
        q = random_q(rng)
        edges = edges_of(tree, q)
        world_from_base = sim.world_from_base(t)
        hand = world_from_base @ lookup(edges, topics.HAND_CAMERA_OPTICAL)
        assert np.allclose(hand, sim.hand_camera_pose(t, q), atol=1e-10)
        nozzle = world_from_base @ lookup(edges, topics.NOZZLE_LINK)
        assert np.allclose(nozzle, sim.nozzle_pose(t, q), atol=1e-10)
        scene = world_from_base @ lookup(edges, topics.SCENE_CAMERA_OPTICAL)
        assert np.allclose(scene, sim.scene_camera_pose(t), atol=1e-10)


def test_scene_camera_optical_frame_looks_forward_down():
    """The standard optical axes: z along the view (forward, pitch below the horizon), x right, y down."""
    edges = {c: (p, T) for p, c, T in KinematicTree.from_urdf(load_robot_urdf()).fixed_transforms()}
    R = lookup(edges, topics.SCENE_CAMERA_OPTICAL)[:3, :3]
    pitch = 0.785  # robot.yaml
    assert np.allclose(R[:, 2], [math.cos(pitch), 0.0, -math.sin(pitch)], atol=1e-12)
    assert np.allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)
    body = lookup(edges, topics.SCENE_CAMERA_LINK)[:3, :3]
    assert np.allclose(body[:, 0], R[:, 2], atol=1e-12)  # the body's x is the optical axis


def test_another_geometry_moves_the_mounts(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text(
        "arm_mount: {xyz: [0.1, 0.2, 0.5], rpy: [0.0, 0.0, 0.3]}\nrow_y: -0.3\n"
        "scene_camera: {xyz: [0.2, 0.0, 0.9], pitch: 0.5}\n"
    )
    geometry = RobotGeometry.load(path)
    tree = KinematicTree.from_urdf(StatePublisherConfig(robot_geometry=str(path)).robot_urdf())
    edges = {c: (p, T) for p, c, T in tree.fixed_transforms()}
    assert np.allclose(lookup(edges, topics.ARM_BASE_LINK), geometry.base_from_arm, atol=1e-12)
    assert np.allclose(lookup(edges, topics.SCENE_CAMERA_OPTICAL), geometry.base_from_scene_camera, atol=1e-12)


def test_the_published_urdf_loads_in_pinocchio_with_the_same_kinematics(model):
    """An independent URDF reader (Pinocchio) on the composed description: frames in base_link."""
    import pinocchio

    pin = pinocchio.buildModelFromXML(load_robot_urdf())
    data = pin.createData()
    base_from_arm = RobotGeometry.load().base_from_arm
    q = np.array([-0.6, -1.1, 1.5, 0.4])
    full = pinocchio.neutral(pin)
    for name, value in zip((*ACTIVE_JOINTS, PASSIVE_JOINT), (*q, -(q[1] + q[2])), strict=True):
        full[pin.joints[pin.getJointId(name)].idx_q] = value
    pinocchio.framesForwardKinematics(pin, data, full)
    R, p = model.nozzle_pose(q)
    assert np.allclose(
        data.oMf[pin.getFrameId(topics.NOZZLE_LINK)].homogeneous, base_from_arm @ tf.make_transform(R, p)
    )


def test_joint_positions_complete_the_passive_wrist_and_ignore_other_joints():
    known = {*ACTIVE_JOINTS, PASSIVE_JOINT}
    got = joint_positions(["elbow", "gripper", "shoulder"], [1.5, 9.0, -1.0], known)
    assert got == {"elbow": 1.5, "shoulder": -1.0, PASSIVE_JOINT: -0.5}
    assert joint_positions([PASSIVE_JOINT, "shoulder", "elbow"], [0.2, -1.0, 1.5], known)[PASSIVE_JOINT] == 0.2
    assert joint_positions(["waist"], [0.1], known) == {"waist": 0.1}  # no passive joint without both


@pytest.mark.parametrize(
    ("names", "positions", "match"),
    [
        (["waist", "elbow"], [0.1], "2 names but 1 positions"),
        (["waist", "waist"], [0.1, 0.2], "twice"),
        (["waist"], [float("nan")], "non-finite"),
    ],
)
def test_bad_joint_states_are_refused(names, positions, match):
    with pytest.raises(InvalidInputError, match=match):
        joint_positions(names, positions, set(ACTIVE_JOINTS))


def test_revolute_and_prismatic_joints_against_hand_written_transforms():
    urdf = """<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="1 0 0" rpy="0 0 1.5707963267948966"/><axis xyz="0 0 2"/></joint>
      <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/><axis xyz="0 1 0"/></joint></robot>"""
    tree = KinematicTree.from_urdf(urdf)
    (_, _, T1), (_, _, T2) = tree.moving_transforms({"j1": 0.3, "j2": 0.25})
    assert np.allclose(T1, tf.make_transform(tf.rot_z(math.pi / 2 + 0.3), [1, 0, 0]))
    assert np.allclose(T2, tf.make_transform(None, [0, 0.25, 0]))
    assert tree.fixed_transforms() == [] and tree.movable_joints == ("j1", "j2")


def _joint(name, parent, child, kind="fixed"):
    return f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/></joint>'


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("<link name='a'", "well-formed"),
        ("<robot><link name='a'/><link name='b'/></robot>", "one root"),
        ("<robot><link name='a'/>" + _joint("j", "a", "x") + "</robot>", "unknown link 'x'"),
        ("<robot><link name='a'/><link name='b'/>" + _joint("j", "a", "b", "floating") + "</robot>", "not supported"),
        (
            "<robot><link name='r'/><link name='a'/><link name='b'/>"
            + _joint("j1", "a", "b")
            + _joint("j2", "b", "a")
            + "</robot>",
            "cycle",
        ),
        (
            "<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/><child link='b'/>"
            "<origin xyz='1 2'/></joint></robot>",
            "need 3 finite numbers",
        ),
        ("<model/>", "<robot>"),
    ],
)
def test_malformed_urdfs_are_refused_with_the_reason(body, match):
    with pytest.raises(InvalidInputError, match=match):
        KinematicTree.from_urdf(body)


def test_compose_refuses_an_arm_urdf_without_arm_base_link_or_with_base_link():
    with pytest.raises(InvalidInputError, match="arm_base_link"):
        compose_urdf("<robot name='x'><link name='tool'/></robot>", RobotGeometry.load())
    with pytest.raises(InvalidInputError, match="base_link"):
        compose_urdf("<robot><link name='arm_base_link'/><link name='base_link'/></robot>", RobotGeometry.load())
    with pytest.raises(InvalidInputError, match="URDF not found"):
        load_robot_urdf("/nonexistent/arm.urdf")


def test_the_composed_urdf_keeps_the_arms_joints_and_comments():
    text = load_robot_urdf()
    assert "PASSIVE wrist pitch" in text  # the arm's comments (they document its numbers)
    assert text.count("<joint ") == URDF_PATH.read_text().count("<joint ") + 3


def test_rpy_of_inverts_rpy_matrix():
    rng = np.random.default_rng(3)
    for r, p, y in rng.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi], size=(200, 3)):
        assert np.allclose(tf.rpy_matrix(*tf.rpy_of(tf.rpy_matrix(r, p, y))), tf.rpy_matrix(r, p, y), atol=1e-12)
    for p in (math.pi / 2, -math.pi / 2):  # gimbal lock: still the same rotation
        R = tf.rpy_matrix(0.4, p, -0.2)
        assert np.allclose(tf.rpy_matrix(*tf.rpy_of(R)), R, atol=1e-9)


def test_transform_stamped_message():
    T = tf.make_transform(tf.rot_x(-0.4), [0.1, -0.2, 0.3])
    msg = transform_stamped(T, "odom", "base_link", 3_000_000_005)
    assert (msg.header.frame_id, msg.child_frame_id, stamp_to_ns(msg.header.stamp)) == (
        "odom",
        "base_link",
        3_000_000_005,
    )
    tr, r = msg.transform.translation, msg.transform.rotation
    assert (tr.x, tr.y, tr.z) == pytest.approx((0.1, -0.2, 0.3))
    assert (r.x, r.y, r.z, r.w) == pytest.approx((math.sin(-0.2), 0.0, 0.0, math.cos(-0.2)))


def test_shipped_yaml_lists_exactly_the_settings():
    path = find_graph(DEFAULT_GRAPH)
    graph = build_graph(load_graph_file(path), source=path)
    files = [resolve_params_file(f, graph.settings, path.parent) for f in graph.node("state_publisher").params_files]
    assert len(files) == 1, files
    values = params_file_values(files[0], "state_publisher")
    assert set(values) == {s.name for s in describe(StatePublisherConfig)}
    assert from_values(StatePublisherConfig, values) == StatePublisherConfig()


def test_quaternion_of_is_exact_to_rounding_for_any_rotation():
    """Against the rotation the quaternion stands for (the standard formula), half turns included."""
    rng = np.random.default_rng(5)
    rotations = [tf.rpy_matrix(*a) for a in rng.uniform(-math.pi, math.pi, size=(300, 3))]
    rotations += [tf.rot_x(math.pi), tf.rot_z(math.pi) @ tf.rot_x(math.pi / 2), -np.eye(3) @ np.diag([1, 1, -1])]
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    rotations.append(2.0 * np.outer(axis, axis) - np.eye(3))  # a half turn about (1, 1, 0)
    for R in rotations:
        x, y, z, w = tf.quaternion_of(R)
        assert math.isclose(x * x + y * y + z * z + w * w, 1.0, rel_tol=1e-14) and w >= 0.0
        M = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        assert np.allclose(M, R, atol=1e-14), R


def test_simulator_odometry_message_is_its_platform_pose(sim):
    from builtin_interfaces.msg import Time

    from spray_sim import truth_messages as tm

    msg = tm.odom_transform(sim, Time(sec=2, nanosec=7))
    (t,) = msg.transforms
    assert (t.header.frame_id, t.child_frame_id, t.header.stamp.sec, t.header.stamp.nanosec) == (
        topics.ODOM,
        topics.BASE_LINK,
        2,
        7,
    )
    T = sim.world_from_base()
    x, y, z, w = t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w
    assert np.allclose([t.transform.translation.x, t.transform.translation.y, t.transform.translation.z], T[:3, 3])
    assert np.allclose((x, y, z, w), tf.quaternion_of(T[:3, :3]))


def test_two_arms_each_under_its_prefix_match_the_simulators_arms():
    """robot_two_arms.yaml: every arm frame and joint under its arm's prefix, one tree from base_link; each arm's
    /tf chain (its joints, prefixed) equals the simulator's own camera and nozzle poses of that arm."""
    two = KinematicTree.from_urdf(load_robot_urdf(robot_geometry="robot_two_arms.yaml"))
    sim2 = Simulation(
        load_scenario(
            None,
            0,
            {"soil": {"tile_size": 512}, "row": {"num_leaves": 3}, "arm": {"robot_geometry": "robot_two_arms.yaml"}},
        ),
        SimConfig(publish_scene_camera=False, render_hand=False),
    )
    assert two.root == topics.BASE_LINK
    for arm in ("arm_front", "arm_rear"):
        assert {f"{arm}/{j}" for j in (*ACTIVE_JOINTS, PASSIVE_JOINT)} <= set(two.movable_joints)
        assert topics.arm_frame(f"{arm}/", topics.NOZZLE_LINK) in two.links
    assert topics.NOZZLE_LINK not in two.links and topics.SCENE_CAMERA_OPTICAL in two.links  # shared frames stay
    rng = np.random.default_rng(5)
    for k, arm in enumerate(("arm_front", "arm_rear")):
        q = random_q(rng)
        known = {j[len(arm) + 1 :] for j in two.movable_joints if j.startswith(arm + "/")}
        positions = {f"{arm}/{n}": v for n, v in joint_positions(ACTIVE_JOINTS, q, known).items()}
        edges = {c: (p, T) for p, c, T in two.fixed_transforms() + two.moving_transforms(positions)}
        for frame, pose in (
            (topics.HAND_CAMERA_OPTICAL, sim2.hand_camera_pose),
            (topics.NOZZLE_LINK, sim2.nozzle_pose),
        ):
            got = sim2.world_from_base(0.0) @ lookup(edges, topics.arm_frame(f"{arm}/", frame))
            assert np.allclose(got, pose(0.0, q, arm=k), atol=1e-10), (arm, frame)
