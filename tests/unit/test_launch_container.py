"""spray_launch.container without a ROS graph: the spec file's checks, component lookup and the factories' node
arguments; and the supervisor's side (one child for a container, its spec file, launch.yaml). The container
running real nodes is in tests/integration/test_launch.py.

Run: scripts/run.sh python -m pytest tests/unit/test_launch_container.py -q
"""

import sys

import pytest
import yaml

from spray_launch.container import ContainerError, load_component, load_spec, main, node_factories
from spray_launch.graph import build_graph
from spray_launch.supervisor import Supervisor


def write(tmp_path, data):
    path = tmp_path / "c.container.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


GOOD = {
    "container": "control",
    "components": [
        {"name": "a", "component": "collections:OrderedDict", "ros_args": ["--ros-args", "-r", "__node:=a"]}
    ],
}


@pytest.mark.parametrize(
    "data, message",
    [
        ("container: [\n", "is not valid YAML"),
        ({"components": GOOD["components"]}, "expected a mapping with 'container'"),
        ({"container": "c", "components": []}, "'components' must be a non-empty list"),
        ({"container": "c", "components": [{"name": "a", "component": "m:C"}]}, "components[0] needs 'name'"),
        ({"container": "c", "components": [{"name": "a", "component": "m:C", "ros_args": [1]}]}, "components[0]"),
        ({**GOOD, "executor": "multi"}, "executor must be one of single_threaded, events"),
    ],
)
def test_bad_spec_files_are_rejected(tmp_path, data, message):
    with pytest.raises(ContainerError) as exc:
        load_spec(write(tmp_path, data))
    assert message in str(exc.value)
    with pytest.raises(ContainerError, match="the container spec not found"):
        load_spec(tmp_path / "missing.yaml")


def test_components_are_looked_up_by_module_and_class():
    import collections

    assert load_component("collections:OrderedDict") is collections.OrderedDict
    for ref, message in (
        ("collections", "expected 'package.module:ClassName'"),
        ("no_such_module_xyz:C", "cannot import no_such_module_xyz"),
        ("collections:no_such_class", "has no class no_such_class"),
        ("collections:namedtuple", "has no class namedtuple"),
    ):  # a function, no class
        with pytest.raises(ContainerError, match=message):
            load_component(ref)


def test_factories_give_each_node_only_its_own_arguments(tmp_path, monkeypatch):
    made = []

    class Fake:
        def __init__(self, **kwargs):
            made.append(kwargs)

    monkeypatch.setitem(sys.modules, "fake_components", type(sys)("fake_components"))
    sys.modules["fake_components"].Fake = Fake
    spec = load_spec(
        write(
            tmp_path,
            {
                "container": "c",
                "components": [
                    {"name": "a", "component": "fake_components:Fake", "ros_args": ["--ros-args", "-r", "__node:=a"]},
                    {"name": "b", "component": "fake_components:Fake", "ros_args": ["--ros-args", "-r", "__node:=b"]},
                ],
            },
        )
    )
    factories = node_factories(spec)
    assert made == []  # built later, by spin_nodes
    for f in factories:
        f()
    assert made == [
        {"cli_args": ["--ros-args", "-r", "__node:=a"], "use_global_arguments": False},
        {"cli_args": ["--ros-args", "-r", "__node:=b"], "use_global_arguments": False},
    ]


def test_main_exits_2_with_the_reason(tmp_path, capsys):
    bad = {"container": "c", "components": [{"name": "a", "component": "nope_xyz:C", "ros_args": []}]}
    assert main([str(write(tmp_path, bad))]) == 2
    assert "cannot import nope_xyz" in capsys.readouterr().err


def test_supervisor_runs_a_container_as_one_child(tmp_path, ros_domain):
    raw = {
        "settings": {"log_dir": str(tmp_path), "domain_id": ros_domain},
        "nodes": [
            {"name": "sim", "module": "some.sim", "exit_ends_run": True},
            {
                "name": "planner",
                "module": "pkg.planner_node",
                "component": "pkg.planner_node:PlannerNode",
                "container": "control",
                "required": False,
                "outputs": {"log": "p.txt"},
                "shutdown_timeout": 7.0,
            },
            {
                "name": "driver",
                "module": "pkg.driver_node",
                "component": "pkg.driver_node:DriverNode",
                "container": "control",
                "parameters": {"rate": 100},
            },
        ],
    }
    run_dir = tmp_path / "run"
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=run_dir)
    sup = Supervisor(g, run_dir)
    sim, control = sup.prepare()
    assert sim.name == "sim" and not sim.members
    assert control.name == "control" and control.members == ["planner", "driver"]
    assert control.label == "container control [planner, driver]"
    assert control.node.spec.required is True  # one required member is enough
    assert control.node.spec.outputs == {"planner.log": "p.txt"}
    assert control.node.spec.shutdown_timeout == 7.0  # the longest of its members'
    assert sim.node.spec.shutdown_timeout is None  # the setting's
    spec_file = run_dir / "params" / "control.container.yaml"
    assert control.argv == [sys.executable, "-m", "spray_launch.container", str(spec_file)]
    assert control.log_path == run_dir / "logs" / "control.log"
    spec = load_spec(spec_file)
    assert [c["name"] for c in spec["components"]] == ["planner", "driver"]
    driver_params = run_dir / "params" / "driver.params.yaml"
    assert spec["components"][1]["ros_args"] == [
        "--ros-args",
        "-r",
        "__node:=driver",
        "--params-file",
        str(driver_params),
    ]
    assert yaml.safe_load(driver_params.read_text())["driver"]["ros__parameters"]["rate"] == 100
    summary = yaml.safe_load((run_dir / "launch.yaml").read_text())
    assert summary["nodes"]["driver"]["container"] == "control" and summary["nodes"]["sim"]["container"] is None
    assert summary["nodes"]["driver"]["argv"][:3] == [sys.executable, "-m", "pkg.driver_node"]  # how it runs alone
    assert summary["processes"] == {
        "sim": {"argv": sim.argv, "nodes": ["sim"], "priority": None},
        "control": {"argv": control.argv, "nodes": ["planner", "driver"], "priority": None},
    }


def test_executor_kinds():
    from spray_core.ros.node import make_executor, spin_nodes

    assert load_spec.__module__ == "spray_launch.container"
    with pytest.raises(ValueError, match="unknown executor 'multi'"):
        make_executor("multi")
    with pytest.raises(ValueError, match="unknown executor 'multi'"):
        spin_nodes([], executor_kind="multi")  # before rclpy.init: nothing to clean up


def test_the_container_executor_setting_reaches_the_spec_file(tmp_path):
    from spray_launch.graph import LaunchError

    nodes = [{"name": "p", "module": "m", "component": "m:P", "container": "c"}]
    with pytest.raises(LaunchError, match="settings.container_executor must be one of"):
        build_graph({"settings": {"container_executor": "multi"}, "nodes": nodes})
    for kind in ("single_threaded", "events"):
        run_dir = tmp_path / kind
        g = build_graph(
            {"settings": {"log_dir": str(tmp_path), "container_executor": kind}, "nodes": nodes}, run_dir=run_dir
        )
        Supervisor(g, run_dir).prepare()
        assert load_spec(run_dir / "params" / "c.container.yaml")["executor"] == kind


def test_without_an_events_executor_the_container_falls_back(monkeypatch, ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from spray_core.ros.node import make_executor

    monkeypatch.setitem(sys.modules, "rclpy.experimental", None)  # an rclpy older than Jazzy's 7.1.4
    rclpy.init(domain_id=ros_domain)
    try:
        executor = make_executor("events")
        assert type(executor) is SingleThreadedExecutor
        executor.shutdown()
    finally:
        rclpy.shutdown()
