"""The stock bring-up `ros2 launch spray_launch spray_run.launch.py`, checked without the launch system (not
installable here): stand-ins of `launch` and `launch_ros` record the actions the installed launch file creates,
for every combination of its arguments, and each is compared with the graph file read independently of
spray_launch.ros_launch (executables installed, params files existing and in the launcher's order, the generated
parameters, remappings, the recorder, the containers, the exit handlers and the exec wrapper as prefix)."""

from __future__ import annotations

import importlib.util
import os
import shlex
import signal
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml

from spray_arm_driver.config import BACKENDS
from spray_core.methods import METHODS
from spray_launch import ros_launch
from spray_launch.graph import (
    MODES,
    build_graph,
    load_graph_file,
    node_parameters,
    package_prefixes,
    resolve_params_file,
)

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros2_ws" / "install"
LAUNCH_FILE = INSTALL / "spray_launch" / "share" / "spray_launch" / "launch" / "spray_run.launch.py"
GRAPH_FILE = ROOT / "src" / "spray_launch" / "config" / "spray_run.yaml"


# ------------------------------------------------------------------------------------------- stand-ins
class Action:
    """A launch entity: keeps its positional and keyword arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs

    def __getattr__(self, name):
        try:
            return self.__dict__["kwargs"][name]
        except KeyError:
            raise AttributeError(name) from None


def _classes(module, *names):
    for name in names:
        setattr(module, name, type(name, (Action,), {}))


@pytest.fixture
def stubs(monkeypatch):
    launch = types.ModuleType("launch")
    launch.actions = types.ModuleType("launch.actions")
    launch.events = types.ModuleType("launch.events")
    launch.events.process = types.ModuleType("launch.events.process")
    launch_ros = types.ModuleType("launch_ros")
    launch_ros.actions = types.ModuleType("launch_ros.actions")
    launch_ros.substitutions = types.ModuleType("launch_ros.substitutions")
    _classes(launch, "LaunchDescription")
    _classes(
        launch.actions,
        "DeclareLaunchArgument",
        "OpaqueFunction",
        "ExecuteProcess",
        "LogInfo",
        "Shutdown",
        "EmitEvent",
        "SetEnvironmentVariable",
        "UnsetEnvironmentVariable",
    )
    _classes(launch.events.process, "SignalProcess")
    launch.events.matches_action = lambda action: ("matches", action)
    _classes(launch_ros.actions, "Node")
    _classes(launch_ros.substitutions, "ExecutableInPackage")
    for m in (launch, launch.actions, launch.events, launch.events.process):
        monkeypatch.setitem(sys.modules, m.__name__, m)
    for m in (launch_ros, launch_ros.actions, launch_ros.substitutions):
        monkeypatch.setitem(sys.modules, m.__name__, m)
    return launch, launch_ros


def load_launch_file():
    assert LAUNCH_FILE.is_file(), f"{LAUNCH_FILE} not installed (scripts/setup.sh)"
    spec = importlib.util.spec_from_file_location("spray_run_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def generate(configurations: dict):
    """The launch file's description and, run as `ros2 launch` would, its OpaqueFunction's actions."""
    description = load_launch_file().generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    values = {name: kw["default_value"] for name, kw in declared.items()}
    values.update(configurations)
    context = types.SimpleNamespace(launch_configurations=values, is_shutdown=False)
    return declared, opaque.kwargs["function"](context)


def by_kind(actions, kind):
    return [a for a in actions if type(a).__name__ == kind]


def process_name(action):
    return action.kwargs["name"]


# ------------------------------------------------------------------------------------- expectations
def expected_graph(mode, method, backend, record, run_dir, extra=()):
    """The graph as the project's launcher builds it from the same overrides for the same run directory."""
    overrides = [f"mode={mode}", f"method={method}", f"record={record}", f"arm_backend={backend}"]
    return build_graph(load_graph_file(GRAPH_FILE), source=GRAPH_FILE, run_dir=run_dir, overrides=[*overrides, *extra])


def installed_executable(package, executable) -> Path:
    return INSTALL / package / "lib" / package / executable


def check_ros_args(ros_args, spec, files, generated):
    """A member's `--ros-args` in the container's spec: the launcher's order (name, files, generated, remaps)."""
    expected = ["--ros-args", "-r", f"__node:={spec.name}"]
    for f in [*files, generated]:
        expected += ["--params-file", str(f)]
    for a, b in spec.remappings:
        expected += ["-r", f"{a}:={b}"]
    assert ros_args == [*expected, *spec.ros_args]


def generated_file(run_dir: Path, name: str) -> Path:
    return run_dir / "params" / f"{name}.params.yaml"


def check_generated(run_dir, spec, use_sim_time, record):
    path = generated_file(run_dir, spec.name)
    doc = yaml.safe_load(path.read_text())
    expected = node_parameters(spec, use_sim_time)
    if spec.package == "spray_sim" and record:
        expected |= {"recorder_node": "rosbag2_recorder", "lockstep_wait_for_recorder": False}
    assert doc == {spec.name: {"ros__parameters": expected}}


# remappings for a lone node and a container's member (the shipped graph has none)
REMAPS = ["scene_localizer.remappings={/perception/crops: /crops}", "planner.remappings={/spray/nozzle: /nozzle}"]
# every mode with every method, recording on and off in turn, the backends in turn (each run of the launch
# description takes about a second: the full product of the four would be minutes with three backends)
# (ros2_control is a real arm's controller: the graph refuses it beside the simulator; test_without_the_simulator)
SIM_BACKENDS = tuple(b for b in BACKENDS if b != "ros2_control")
COMBINATIONS = [
    (mode, method, SIM_BACKENDS[i % len(SIM_BACKENDS)], ("true", "false")[(i + j) % 2])
    for i, (j, mode, method) in enumerate((j, m, x) for j, m in enumerate(MODES) for x in METHODS)
]


@pytest.mark.parametrize(("mode", "method", "backend", "record"), COMBINATIONS)
def test_launch_file_starts_the_graph_files_nodes(stubs, tmp_path, mode, method, backend, record):
    declared, actions = generate(
        {
            "mode": mode,
            "method": method,
            "backend": backend,
            "record": record,
            "overrides": shlex.join([f"log_dir={tmp_path}", *REMAPS]),
        }
    )
    assert set(declared) >= {"mode", "method", "backend", "record"}
    assert declared["backend"]["choices"] == list(BACKENDS) and declared["mode"]["choices"] == list(MODES)
    (run_dir,) = list(tmp_path.iterdir())
    graph = expected_graph(mode, method, backend, record, run_dir, REMAPS)
    assert graph.node("scene_localizer").remappings == [("/perception/crops", "/crops")]
    recording = record == "true"
    graph_dir = GRAPH_FILE.parent
    nodes = {process_name(a): a for a in by_kind(actions, "Node")}
    processes = {process_name(a): a for a in by_kind(actions, "ExecuteProcess")}
    containers = {}
    for n in graph.nodes:
        files = [resolve_params_file(f, graph.settings, graph_dir) for f in n.params_files]
        assert all(f.is_file() for f in files)
        if (n.package, n.executable) == ros_launch.RECORDER:
            cmd = processes[n.name].kwargs["cmd"]
            assert cmd[:7] == ["ros2", "bag", "record", "-s", "mcap", "-o", str(run_dir / "bag")]
            assert cmd[7:] == graph.settings["record_options"]["args"]  # ["--all"]
            continue
        assert installed_executable(n.package, n.executable).is_file(), (n.package, n.executable)
        check_generated(run_dir, n, mode == "lockstep", recording)
        if n.container:
            containers.setdefault(n.container, []).append((n, files))
            assert n.name not in nodes
            continue
        node = nodes[n.name]
        assert (node.package, node.executable) == (n.package, n.executable)
        assert node.parameters == [str(f) for f in files] + [str(generated_file(run_dir, n.name))]
        assert node.remappings == n.remappings and node.arguments == n.args and node.ros_arguments == n.ros_args
    assert ("recorder" in processes) == recording
    for name, members in containers.items():
        cmd = processes[name].kwargs["cmd"]
        assert (cmd[0].executable, cmd[0].package) == ("container", "spray_launch")
        assert installed_executable("spray_launch", "container").is_file()
        spec = yaml.safe_load(Path(cmd[1]).read_text())
        assert [c["name"] for c in spec["components"]] == [m.name for m, _ in members]
        for c, (m, files) in zip(spec["components"], members, strict=True):
            assert c["component"] == m.component
            check_ros_args(c["ros_args"], m, files, generated_file(run_dir, m.name))
    started = set(nodes) | set(processes)
    assert started == {n.name for n in graph.nodes if not n.container} | set(containers)
    sim = yaml.safe_load(generated_file(run_dir, "simulator").read_text())["simulator"]["ros__parameters"]
    assert sim["mode"] == mode and sim["startup_wait_for_recorder"] is recording
    planner = yaml.safe_load(generated_file(run_dir, "planner").read_text())["planner"]["ros__parameters"]
    driver = yaml.safe_load(generated_file(run_dir, "velocity_driver").read_text())
    assert planner["method"] == method and driver["velocity_driver"]["ros__parameters"]["backend"] == backend


def test_compose_false_starts_each_node_alone(stubs, tmp_path):
    _, actions = generate({"overrides": f"log_dir={tmp_path} compose=false record=false"})
    nodes = {process_name(a): a for a in by_kind(actions, "Node")}
    (run_dir,) = list(tmp_path.iterdir())
    graph = expected_graph("lockstep", "potential_field", "sim", "false", run_dir, ["compose=false"])
    assert set(nodes) == {n.name for n in graph.nodes}
    assert nodes["planner"].executable == "planner" and not by_kind(actions, "ExecuteProcess")


def test_exit_handlers_stop_the_arm_and_end_the_run(stubs, tmp_path):
    _, actions = generate({"overrides": f"log_dir={tmp_path}"})
    procs = {process_name(a): a for a in by_kind(actions, "Node") + by_kind(actions, "ExecuteProcess")}
    guard = procs["arm_guard"]
    running = types.SimpleNamespace(is_shutdown=False)

    def kinds(result):
        return [type(a).__name__ for a in result or []]

    # a required process dies: the guard gets SIGUSR1 (it stops the arm), then the launch shuts down
    died = procs["control"].kwargs["on_exit"](types.SimpleNamespace(returncode=-9), running)
    assert kinds(died) == ["LogInfo", "EmitEvent", "Shutdown"]
    event = died[1].kwargs["event"]
    assert event.kwargs["signal_number"] == signal.SIGUSR1 and event.kwargs["process_matcher"] == ("matches", guard)
    # the simulator's exit 0 ends the run (stop_arm: on_failure, so no stop); its failure is a required death
    done = procs["simulator"].kwargs["on_exit"](types.SimpleNamespace(returncode=0), running)
    assert kinds(done) == ["LogInfo", "Shutdown"]
    assert "EmitEvent" in kinds(procs["simulator"].kwargs["on_exit"](types.SimpleNamespace(returncode=1), running))
    # a node that is not required is reported only; nothing happens while the launch shuts down anyway
    assert kinds(procs["evaluator"].kwargs["on_exit"](types.SimpleNamespace(returncode=1), running)) == ["LogInfo"]
    stopping = types.SimpleNamespace(is_shutdown=True)
    assert procs["control"].kwargs["on_exit"](types.SimpleNamespace(returncode=-2), stopping) is None
    # the recorder's long drain, the others' shutdown_timeout
    assert procs["recorder"].kwargs["sigterm_timeout"] == "30.0" and guard.kwargs["sigterm_timeout"] == "5.0"


def test_prefix_is_the_exec_wrapper_and_runs(stubs, tmp_path):
    _, actions = generate({"overrides": f"log_dir={tmp_path}"})
    procs = {process_name(a): a for a in by_kind(actions, "Node") + by_kind(actions, "ExecuteProcess")}
    guard = shlex.split(procs["arm_guard"].kwargs["prefix"])
    assert guard[-1] == "--" and Path(guard[3]).name == "child.py" and Path(guard[3]).is_file()
    assert guard[guard.index("--death-signal") + 1] == "USR1" and guard[guard.index("--block-signal") + 1] == "USR1"
    sim = shlex.split(procs["simulator"].kwargs["prefix"])
    assert sim[sim.index("--nice") + 1] == "-10" and "--block-signal" not in sim
    assert sim[sim.index("--parent") + 1] == str(os.getpid())
    # as launch runs it: prefix + command (the wrapper checks that its parent is the launching process)
    out = subprocess.run(
        [*shlex.split(procs["evaluator"].kwargs["prefix"]), sys.executable, "-c", "print('ran')"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0 and out.stdout.strip() == "ran", out.stderr


def test_environment_and_fast_dds_profile(stubs, tmp_path, monkeypatch):
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    _, actions = generate({"overrides": f"log_dir={tmp_path} domain_id=7"})
    env = {a.args[0]: a.args[1] for a in by_kind(actions, "SetEnvironmentVariable")}
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    (prefix,) = package_prefixes("spray_core", {})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(prefix / "share/spray_core/config/fastdds_profile.xml")
    # no static peers in the graph file: an inherited ROS_STATIC_PEERS is removed; with peers, those
    assert "ROS_STATIC_PEERS" not in env
    assert [a.args[0] for a in by_kind(actions, "UnsetEnvironmentVariable")] == ["ROS_STATIC_PEERS"]
    _, actions = generate({"overrides": f"log_dir={tmp_path} static_peers=[10.0.0.2,10.0.0.3]"})
    env = {a.args[0]: a.args[1] for a in by_kind(actions, "SetEnvironmentVariable")}
    assert env["ROS_STATIC_PEERS"] == "10.0.0.2;10.0.0.3" and not by_kind(actions, "UnsetEnvironmentVariable")


@pytest.mark.parametrize(
    ("configurations", "message"),
    [
        ({"backend": "teleport"}, "backend:='teleport'"),
        ({"record": "yes"}, "record:='yes'"),
        ({"overrides": "planner.no_such_parameter=1"}, "no_such_parameter"),
        ({"overrides": "'unclosed"}, "overrides"),
        ({"graph": "no_such_graph"}, "no_such_graph"),
    ],
)
def test_bad_arguments_fail_before_anything_starts(stubs, tmp_path, configurations, message):
    configurations.setdefault("overrides", "")
    configurations["overrides"] += f" log_dir={tmp_path}" if "'" not in configurations["overrides"] else ""
    with pytest.raises(RuntimeError, match=message):
        generate(configurations)
    assert not any(tmp_path.iterdir())  # no run directory


def test_ros2_bag_topic_options():
    assert ros_launch.ros2_bag_topic_args(["--all"]) == ["--all"]
    assert ros_launch.ros2_bag_topic_args(["/a", "--topics", "/b", "/c"]) == ["/a", "--topics", "/b", "/c"]
    # spray_bag's -e is its exclude regex, rosbag2's -e its include regex
    assert ros_launch.ros2_bag_topic_args(["-a", "-e", "/sim/.*"]) == ["-a", "--exclude-regex", "/sim/.*"]
    with pytest.raises(ValueError, match="--image-format"):
        ros_launch.ros2_bag_topic_args(["--image-format", "jpeg"])


def test_without_the_simulator(stubs, tmp_path):
    # a real arm behind ros2_control and real cameras: the simulator (and the evaluator, which judges from its
    # truth) left out, realtime
    _, actions = generate(
        {
            "mode": "realtime",
            "backend": "ros2_control",
            "overrides": f"log_dir={tmp_path} simulator.enabled=false evaluator.enabled=false",
        }
    )
    started = {process_name(a) for a in by_kind(actions, "Node") + by_kind(actions, "ExecuteProcess")}
    assert started == {"arm_guard", "recorder", "state_publisher", "control", "scene_localizer"}
    (run_dir,) = list(tmp_path.iterdir())
    params = yaml.safe_load(generated_file(run_dir, "scene_localizer").read_text())
    assert params["scene_localizer"]["ros__parameters"]["use_sim_time"] is False
    driver = yaml.safe_load(generated_file(run_dir, "velocity_driver").read_text())
    assert driver["velocity_driver"]["ros__parameters"]["backend"] == "ros2_control"
