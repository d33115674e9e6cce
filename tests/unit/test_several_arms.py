"""Several arms on one robot (issue 20): the robot file, the per-arm graph, the simulator's arms, the spray
evaluation of several nozzles and the closed loop with the crop scheduler."""

import numpy as np
import pytest
import yaml

from spray_core import transforms as tf
from spray_core.arm_model import ARM_HORIZONTAL_EXTENT, Q_MAX, Q_MIN, ArmModel
from spray_core.errors import InvalidInputError
from spray_core.robot import ROBOT_YAML, RobotGeometry, min_arm_separation
from spray_eval.metrics import SprayEvaluator
from spray_launch.cli import DEFAULT_GRAPH, find_graph
from spray_launch.graph import LaunchError, build_graph, command_line, load_graph_file, params_document
from spray_sim.scenario import load_scenario
from spray_sim.simulation import SimConfig, Simulation

TWO = "robot_two_arms.yaml"


def _robot_file(tmp_path, arms):
    data = yaml.safe_load(ROBOT_YAML.read_text())
    del data["arm_mount"]
    data["arms"] = arms
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_arm_extent_bounds_every_frame_over_the_joint_ranges():
    # the separation rule rests on it: sampled independently of the constant's own comment
    arm, rng = ArmModel(), np.random.default_rng(3)
    frames = ["upper_arm_link", "forearm_link", "wrist_link", "tool_flange", "hand_camera_optical", "nozzle_link"]
    worst = 0.0
    for q in Q_MIN + rng.random((3000, 4)) * (Q_MAX - Q_MIN):
        for frame in frames:
            worst = max(worst, float(np.hypot(*arm.frame_pose(q, frame)[1][:2])))
    assert 0.4 < worst <= ARM_HORIZONTAL_EXTENT
    assert min_arm_separation() == pytest.approx(2 * ARM_HORIZONTAL_EXTENT)


def test_robot_files_one_arm_and_two():
    one = RobotGeometry.load()
    assert one.arm_names == ("",) and one.arms[0].namespace == "" and one.arms[0].frame_prefix == ""
    two = RobotGeometry.load(TWO)  # a bare name: the file shipped beside robot.yaml
    assert two.arm_names == ("arm_front", "arm_rear")
    assert two.arm("arm_rear").namespace == "/arm_rear" and two.arm("arm_rear").frame_prefix == "arm_rear/"
    # the single arm's mount moved 0.475 m ahead and behind
    for name, dx in (("arm_front", 0.475), ("arm_rear", -0.475)):
        np.testing.assert_allclose(two.arm(name).base_from_arm[:3, :3], one.base_from_arm[:3, :3])
        np.testing.assert_allclose(two.for_arm(name).base_from_arm[:3, 3], one.base_from_arm[:3, 3] + [dx, 0, 0])
    assert two.arm("") is two.arms[0]
    with pytest.raises(InvalidInputError, match="no arm 'arm_x'"):
        two.arm("arm_x")


def test_robot_file_refusals(tmp_path):
    mount = {"xyz": [0.0, 0.0, 0.38], "rpy": [0.0, 0.0, -0.97]}
    with pytest.raises(InvalidInputError, match="closer than"):
        RobotGeometry.load(
            _robot_file(tmp_path, [{"name": "a", **mount}, {"name": "b", **mount, "xyz": [-0.5, 0, 0.38]}])
        )
    with pytest.raises(InvalidInputError, match="repeat"):
        RobotGeometry.load(
            _robot_file(tmp_path, [{"name": "a", **mount}, {"name": "a", **mount, "xyz": [-1, 0, 0.38]}])
        )
    with pytest.raises(InvalidInputError, match="letters, digits"):
        RobotGeometry.load(_robot_file(tmp_path, [{"name": "/bad", **mount}]))
    with pytest.raises(InvalidInputError, match="xyz and rpy"):
        RobotGeometry.load(_robot_file(tmp_path, [{"name": "a", "xyz": [0, 0, 0.38]}]))


def _graph(*overrides):
    path = find_graph(DEFAULT_GRAPH)
    return build_graph(load_graph_file(path), source=path, overrides=["record=false", *overrides])


def test_one_arm_graph_keeps_the_root_namespace():
    g = _graph()
    planner = g.node("planner")
    assert planner.namespace == "" and planner.node_name == "planner" and planner.container == "control"
    assert "crop_scheduler" in g.disabled
    assert params_document(planner, True).keys() == {"planner"}


def test_two_arm_graph_runs_each_chain_in_its_arms_namespace():
    g = _graph(f"robot_geometry={TWO}")
    names = {n.name for n in g.nodes}
    for arm in ("arm_front", "arm_rear"):
        for node in ("velocity_driver", "planner", "moment_extractor"):
            spec = g.node(f"{arm}_{node}")
            assert (spec.namespace, spec.node_name, spec.container) == (f"/{arm}", node, f"{arm}_control")
            assert params_document(spec, True).keys() == {f"/{arm}/{node}"}  # rcl matches the qualified name
    assert {"simulator", "scene_localizer", "crop_scheduler", "arm_guard"} <= names and "planner" not in names
    guard = g.node("arm_guard")  # one computer: its guard stops both arms
    assert guard.args[guard.args.index("--arm-namespaces") + 1] == "/arm_front,/arm_rear"


def test_a_computers_arm_guard_stops_the_arms_it_runs_and_only_those():
    # another computer's arm is its own guard's: stopping it from here would fight its live chain
    g = _graph(f"robot_geometry={TWO}", "local_arms=[arm_rear]")
    guard = g.node("arm_guard")
    assert guard.args[guard.args.index("--arm-namespaces") + 1] == "/arm_rear"
    assert {n.name for n in g.nodes} >= {"arm_rear_planner"} and "arm_front_planner" not in {n.name for n in g.nodes}
    # a computer with no arm's chain (the robot's, the sensors and the scheduler) has nothing for a guard to stop
    with pytest.raises(LaunchError, match=r"arm_guard.*runs none.*enabled=false"):
        _graph(f"robot_geometry={TWO}", "local_arms=[]")
    names = {n.name for n in _graph(f"robot_geometry={TWO}", "local_arms=[]", "arm_guard.enabled=false").nodes}
    assert "arm_guard" not in names and "crop_scheduler" in names


def test_a_per_arm_node_gets_its_files_values_under_its_own_name():
    from spray_launch.graph import ResolvedNode, resolve_programs

    g = _graph(f"robot_geometry={TWO}", "planner.servo_gain=12")
    node = next(n for n in resolve_programs(g) if n.spec.name == "arm_rear_planner")
    assert node.params_files == []  # the package file's `planner:` entry would not reach /arm_rear/planner
    assert node.spec.parameters["servo_gain"] == 12 and "method" in node.spec.parameters
    argv = command_line(ResolvedNode(node.spec, ["planner"], []), None)
    assert argv[argv.index("__node:=planner") + 2] == "__ns:=/arm_rear"


def test_a_bad_robot_file_fails_the_graph():
    with pytest.raises(LaunchError, match="robot_geometry"):
        _graph("robot_geometry=/no/such/robot.yaml")


def test_the_simulator_carries_every_arm_with_its_own_camera():
    cfg = SimConfig(pixel_noise=False, motion_blur=False, publish_scene_camera=False)
    sim = Simulation(load_scenario(None, 2, {"arm": {"robot_geometry": TWO}}), cfg)
    assert [a.name for a in sim.arms] == ["arm_front", "arm_rear"]
    # the same joints on each mount: the cameras 0.95 m apart along the row, the images different
    np.testing.assert_allclose(sim.arms[0].dynamics.q, sim.arms[1].dynamics.q, atol=1e-9)
    d = sim.hand_camera_pose(arm=0)[:3, 3] - sim.hand_camera_pose(arm=1)[:3, 3]
    np.testing.assert_allclose(
        d, tf.apply(sim.world_from_base(), [0.95, 0, 0]) - sim.world_from_base()[:3, 3], atol=1e-12
    )
    assert not np.array_equal(sim.render("hand", arm=0), sim.render("hand", arm=1))
    # a command moves its own arm only
    q0 = [a.dynamics.q.copy() for a in sim.arms]
    sim.push_command(0, [0.5, 0.0, 0.0, 0.0], effective_ns=0, arm=1)
    for _ in range(5):
        sim.advance()
    assert sim.arms[1].dynamics.q[0] - q0[1][0] > 1e-4
    np.testing.assert_array_equal(sim.arms[0].dynamics.q, q0[0])
    assert sim.rear_offset == pytest.approx(0.95)


def test_the_evaluator_follows_each_nozzle_on_its_own():
    ev = SprayEvaluator([(0, 0.05, 0.1), (1, 0.05, 0.1)], spray_duration=0.5)
    for k in range(31):  # nozzle 0 on leaf 0 and nozzle 1 on leaf 1 at once, 0.6 s; interleaved samples
        ev.sample(k * 0.02, True, 0, 0.01, 0.01, nozzle=0)
        ev.sample(k * 0.02, True, 1, 0.01, 0.01, nozzle=1)
    ev.sample(0.62, False, 0, 0.0, 0.0, nozzle=0)
    ev.sample(0.62, False, 1, 0.0, 0.0, nozzle=1)
    results = {r.leaf_id: r for r in ev.results()}
    assert all(r.reason == "" and r.sprays == 1 for r in results.values())
    assert results[0].longest_spray == pytest.approx(0.62) and results[1].longest_spray == pytest.approx(0.62)


def test_a_per_arm_node_keeps_the_modes_clock():
    from spray_launch.graph import resolve_programs

    for mode, sim_time in (("lockstep", True), ("realtime", False)):
        g = _graph(f"robot_geometry={TWO}", f"mode={mode}")
        nodes = {n.spec.name: n.spec for n in resolve_programs(g)}
        # driver.yaml says use_sim_time: false; the graph's mode decides, as for the one-arm graph
        assert nodes["arm_rear_velocity_driver"].parameters["use_sim_time"] is sim_time
        assert nodes["simulator"].parameters["use_sim_time"] is False  # its own wall clock, as it says
