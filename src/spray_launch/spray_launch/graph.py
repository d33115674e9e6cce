"""The graph file of the launcher: parsing, validation, `--set` overrides, substitutions, command lines and the
generated ROS parameter files. Plain Python (no rclpy): everything here is unit-tested without a ROS graph.

A graph file:

    settings:                       # every key is optional; defaults in SETTINGS_DEFAULTS
      mode: lockstep                # lockstep | realtime; use_sim_time = (mode == lockstep) unless a node sets it
      method: potential_field       # potential_field | baseline (the planner reads ${method})
      domain_id: 0                  # ROS_DOMAIN_ID of every child; null = the launcher's own ROS_DOMAIN_ID (or 0)
      log_dir: out/runs             # a run directory <log_dir>/<date-time>_<graph name> is created per run
      record: true                  # nodes with `enabled: ${record}` (the recorder) start only when true
      record_options: {}            # free mapping, read by the recorder node's args/parameters via ${record_options.x}
      compose: true                 # nodes with a `container` run in it; false: every node in its own process
      container_executor: events    # single_threaded (default) | events: the containers' rclpy executor
      stop_arm: on_failure          # on_failure (a required node's death) | always (also at the end) | never
      stop_arm_duration: 1.0        # s of zero commands (the guard's --duration ${stop_arm_duration})
      arm_guard: arm_guard          # the node that stops the arm when the launcher triggers it; null: none
      clean_shm: true               # at start: `fastdds shm clean` (segments of dead processes; live ones stay)
      arm_backend: sim              # the driver's backend (${arm_backend}); serial: ${serial_device} is true
    nodes:
      - name: simulator             # ROS node name (-r __node:=name), log file name, params file key
        package: spray_sim          # with `executable`: ros2_ws/install/<package>/lib/<package>/<executable>
        executable: simulator       # or `module: spray_sim.sim_node` (python -m) or `program: path/to/file.py`
        params_files: [pkg://spray_sim/config/sim.yaml]   # pkg://<package>/<path in share>, or a path
        parameters: {mode: "${mode}", use_sim_time: false}  # inline, written to the generated params file
        remappings: {/old: /new}    # -r /old:=/new
        args: []                    # program arguments before --ros-args
        ros_args: []                # extra arguments after --ros-args
        env: {}                     # extra environment variables
        required: true              # its unexpected death ends the run (after stopping the arm)
        exit_ends_run: false        # an exit with code 0 ends the run normally
        enabled: true               # or "${record}" ...
        quiet: false                # no console copy of its output (the log file always has it)
        outputs: {}                 # label -> path, printed at the end of the run (e.g. the bag)
        pass_ros_args: true         # false: a program that is no ROS node gets no --ros-args (nor params file)
        component: spray_planner.planner_node:PlannerNode   # the node class (module:Class), for a container
        container: control          # nodes naming the same container run in one process (settings.compose)
        shutdown_timeout: 30.0      # this node's s after SIGINT (and SIGTERM); null: settings.shutdown_timeout
        priority: {nice: -10}       # OS scheduling priority (see below); or {policy: fifo, priority: 10}
        config: spray_planner.config:PlannerConfig   # its typed configuration, when spray_launch.validation's
                                    # CONFIG_CLASSES does not know its program (parameters checked before start)
        follow: {arm_accel: planner.rendezvous_accel}   # parameters that take another node's value (below)

Containers (the project's component composition, rclpy has none): with `settings.compose` true (the default),
the nodes naming the same `container` run as one process, `spray_launch.container`, each built from its
`component` class with its own command line's ROS arguments (name, params files, remappings) and all spun by one
executor: a message between them skips the process switch and the DDS transport (latency). The process is
supervised as one child named after the container: required if any member is, its log holds every member's
output. With `--set compose=false` every node runs alone from its `executable`/`module`/`program`, the same
parameters. A composed node takes no program `args` and cannot `exit_ends_run`.

Scheduling priority (`priority`, optional; none: the launcher's own): `{nice: N}` (N in -20..19, lower is
higher priority; below 0 needs CAP_SYS_NICE / root) or `{policy: fifo, priority: P}` (also `rr`; P in 1..99,
SCHED_FIFO / SCHED_RR where the system permits real time). The launcher's exec wrapper (`spray_launch.child`)
applies it before exec, so every thread the node creates inherits it; a request the system refuses (EPERM)
leaves the node at normal priority, and the launcher's console says so. A container gets the highest of its
members' priorities (real time above any nice value, then the higher priority / the lower nice). The shipped
graph sets none (the realtime benchmark decides).

Substitutions: `${name}` in any string of a node (settings keys, dotted into mappings such as
`${record_options.topics}`, plus `run_dir`, `graph_dir`, `use_sim_time`, `mode`, ...). A string that is exactly
`${name}` takes the value's type (`enabled: ${record}` is a bool); in `args` and `ros_args` such an item whose value
is a list is expanded into several arguments. An unknown name is an error.

Overrides (`--set key=value`, value parsed as YAML): `mode=realtime`, `record=false`, `record_options.x=1`
(settings); `simulator.required=false` (a node field); `planner.servo_gain=12`, the shorthand of
`planner.parameters.servo_gain=12` (an inline parameter: any key after the node's name that is not a node field;
dots nest, `scene_localizer.segmentation.scale=1`). A parameter named like a node field needs the long form.

Followed parameters (`follow`: own name -> `<node>.<parameter>`): the parameter starts with the value the other node
starts with (its params files, inline parameters and `--set` overrides: `node_parameter_values`), written as an
inline parameter: a value two nodes must share (the crop scheduler plans with the planner's spray duration and
braking) is set in one place. Setting a followed parameter itself is an error that names the one to set.

The parameters a node starts with (`node_parameter_values`): its params files in order, then the generated params
file with the inline parameters (and use_sim_time), then its `ros_args`, merged as rcl merges them. The closed loop
(spray_eval.configuration) builds each component's typed configuration from these values, so the graph and the
in-process loop run with the same ones.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spray_core.config import ConfigError, flatten_parameters, load_yaml_file, params_file_values
from spray_core.methods import METHODS


class LaunchError(ValueError):
    """A graph file, an override or a node's program is invalid; the message says which and why."""


MODES = ("lockstep", "realtime")
STOP_ARM_POLICIES = ("on_failure", "always", "never")
CONTAINER_EXECUTORS = ("single_threaded", "events")  # spray_core.ros.node.EXECUTORS (no rclpy import here)

SETTINGS_DEFAULTS: dict = {
    "mode": "lockstep",
    "method": "potential_field",
    "domain_id": None,  # None: the launcher's ROS_DOMAIN_ID, else 0
    "log_dir": "out/runs",
    "record": True,
    "record_options": {},
    "live_view": False,  # nodes with `enabled: ${live_view}` (spray_live_view's node) start only when true
    "quiet": False,  # no console copy of any node's output
    "shutdown_timeout": 5.0,  # s after SIGINT before SIGTERM, and again before SIGKILL
    "stop_arm": "on_failure",  # on_failure | always (also on Ctrl-C / normal end) | never
    "stop_arm_duration": 1.0,  # s the arm guard keeps publishing zero velocity and nozzle closed (its --duration)
    "arm_guard": "arm_guard",  # the node that stops the arm when triggered (spray_arm_driver's arm_guard); null: none
    "clean_shm": True,  # at start, `fastdds shm clean`: the shared memory of dead processes out of /dev/shm
    "install_dir": None,  # colcon install folder; None: $SPRAY_ROOT/ros2_ws/install, then AMENT_PREFIX_PATH
    "python": None,  # interpreter for `module` and `program` nodes; None: the launcher's
    "log_tail_lines": 20,  # last log lines shown when a node dies
    "compose": True,  # nodes naming a `container` run in it (one process); false: each node in its own
    "container_executor": "single_threaded",  # a container's executor: single_threaded | events (rclpy's)
    "arm_backend": "sim",  # the driver's backend (${arm_backend}, checked as its parameter); "serial": ${serial_device}
    # the robot file ('': spray_core's robot.yaml, one arm): its arms give the `per_arm` nodes, ${robot_geometry}
    "robot_geometry": "",
    # the arms whose per_arm nodes this launcher starts (null: every arm): a computer per arm runs its own
    "local_arms": None,
    # DDS discovery of every node (ROS_AUTOMATIC_DISCOVERY_RANGE): LOCALHOST keeps the graph on this computer
    # (secure by default); SUBNET for a robot of several computers, with their addresses in static_peers
    "discovery_range": "LOCALHOST",
    # ROS_STATIC_PEERS of every node: the other computers (addresses or host names); []: none (one the launcher
    # inherited is removed, so the graph file alone says who else can discover the graph)
    "static_peers": [],
}
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")

NODE_KEYS = (
    "name",
    "package",
    "executable",
    "module",
    "program",
    "params_files",
    "parameters",
    "remappings",
    "args",
    "ros_args",
    "env",
    "required",
    "exit_ends_run",
    "enabled",
    "quiet",
    "outputs",
    "pass_ros_args",
    "component",
    "container",
    "shutdown_timeout",
    "priority",
    "config",
    "per_arm",
    "follow",
)
GRAPH_KEYS = ("settings", "nodes")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_VAR_RE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_.]*)\}")
_COMPONENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_]*$")


@dataclass
class NodeSpec:
    """One node of the graph after validation, substitution and resolution of its program."""

    name: str
    package: str | None = None
    executable: str | None = None
    module: str | None = None
    program: str | None = None
    params_files: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)
    remappings: list = field(default_factory=list)  # [(from, to)]
    args: list = field(default_factory=list)
    ros_args: list = field(default_factory=list)
    env: dict = field(default_factory=dict)
    required: bool = True
    exit_ends_run: bool = False
    enabled: bool = True
    quiet: bool = False
    outputs: dict = field(default_factory=dict)
    pass_ros_args: bool = True
    component: str | None = None  # "module:Class" of the node, built by a container
    container: str | None = None  # the container it runs in (None: its own process, or compose is off)
    shutdown_timeout: float | None = None  # s it gets after SIGINT, then after SIGTERM (None: the setting's)
    priority: dict | None = None  # {"nice": n} or {"policy": "fifo"|"rr", "priority": p} (None: inherited)
    config: str | None = None  # "module:Class" of its typed configuration (None: spray_launch.validation's registry)
    namespace: str = ""  # a per_arm node on a robot of several arms: the arm's ("/arm_rear"); "": the root
    ros_name: str = ""  # its ROS node name when it differs from `name` (per-arm copies: `planner` in /arm_rear)
    follow: dict = field(default_factory=dict)  # own parameter -> (node, parameter) whose value it starts with

    @property
    def node_name(self) -> str:
        """The ROS node name (`name` is the graph's: unique, also for the per-arm copies)."""
        return self.ros_name or self.name

    @property
    def fully_qualified_name(self) -> str:
        return f"{self.namespace}/{self.node_name}"


@dataclass
class Graph:
    settings: dict
    nodes: list  # [NodeSpec], enabled ones only
    source: Path | None = None
    disabled: list = field(default_factory=list)  # names of the nodes left out (enabled: false)

    @property
    def use_sim_time(self) -> bool:
        return self.settings["mode"] == "lockstep"

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)


# --------------------------------------------------------------------------------------------- loading
def load_graph_file(path) -> dict:
    """The raw mapping of a graph file (YAML), with a clear error for a missing or malformed file."""
    path = Path(path)
    data = load_yaml_file(path, "graph file", LaunchError)
    if not isinstance(data, dict):
        raise LaunchError(f"graph file {path}: the top level must be a mapping with 'settings' and 'nodes'")
    return data


def parse_override(text: str) -> tuple[str, object]:
    """`"a.b=value"` -> ("a.b", yaml value). `record=false` gives False, `seed=3` gives 3, `x=` gives ""."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise LaunchError(f"--set {text!r}: expected key=value")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError as exc:
        raise LaunchError(f"--set {text!r}: value is not valid YAML: {exc}") from exc
    return key, parsed


def apply_overrides(raw: dict, overrides) -> dict:
    """A copy of the raw graph with `--set` overrides ("key=value" strings or (key, value) pairs) applied."""
    data = copy.deepcopy(raw)
    settings = data.setdefault("settings", {}) or {}
    data["settings"] = settings
    nodes = data.get("nodes") or []
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        head, _, rest = key.partition(".")
        named_node = any(isinstance(n, dict) and n.get("name") == head for n in nodes)
        # a setting, unless it has sub-keys and a node has its name (`arm_guard.enabled`: the node, not the setting)
        if head in SETTINGS_DEFAULTS and not (rest and head != "record_options" and named_node):
            if rest:
                if head != "record_options":
                    raise LaunchError(f"--set {key}: setting {head!r} has no sub-keys")
                if not isinstance(settings.get(head), dict):
                    settings[head] = {}
                _set_path(settings[head], rest.split("."), value, key)
            else:
                settings[head] = value
            continue
        matches = [n for n in nodes if isinstance(n, dict) and n.get("name") == head]
        if not matches:
            names = [n.get("name") for n in nodes if isinstance(n, dict)]
            raise LaunchError(
                f"--set {key}: {head!r} is neither a setting ({', '.join(SETTINGS_DEFAULTS)}) "
                f"nor a node of the graph ({', '.join(map(str, names))})"
            )
        node = matches[0]
        fname, _, sub = rest.partition(".")
        if not fname or fname == "name":
            raise LaunchError(
                f"--set {key}: {fname!r} is not a node field; use one of "
                f"{', '.join(k for k in NODE_KEYS if k != 'name')} "
                f"or a parameter ({head}.<parameter>=value)"
            )
        if fname not in NODE_KEYS:  # the shorthand: <node>.<parameter>=value
            fname, sub = "parameters", rest
        if sub:
            if fname not in ("parameters", "env", "outputs", "priority"):
                raise LaunchError(f"--set {key}: node field {fname!r} has no sub-keys")
            if not isinstance(node.get(fname), dict):
                node[fname] = {}
            _set_path(node[fname], sub.split("."), value, key)
        else:
            node[fname] = value
    return data


def _set_path(target: dict, parts: list, value, key: str) -> None:
    for p in parts[:-1]:
        nxt = target.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise LaunchError(f"--set {key}: {p!r} is not a mapping")
        target = nxt
    target[parts[-1]] = value


def _check_keys(mapping: Mapping, allowed, where: str) -> None:
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise LaunchError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(allowed)}")


def validate_settings(given: dict | None, source: str) -> dict:
    """The settings with defaults filled in, checked; raises LaunchError naming the bad key."""
    given = given or {}
    if not isinstance(given, dict):
        raise LaunchError(f"{source}: 'settings' must be a mapping")
    _check_keys(given, tuple(SETTINGS_DEFAULTS), f"{source}: settings")
    s = copy.deepcopy(SETTINGS_DEFAULTS)
    s.update(copy.deepcopy(given))
    if s["mode"] not in MODES:
        raise LaunchError(f"{source}: settings.mode must be one of {list(MODES)}, got {s['mode']!r}")
    if s["method"] not in METHODS:
        raise LaunchError(f"{source}: settings.method must be one of {list(METHODS)}, got {s['method']!r}")
    if s["container_executor"] not in CONTAINER_EXECUTORS:
        raise LaunchError(
            f"{source}: settings.container_executor must be one of {list(CONTAINER_EXECUTORS)}, "
            f"got {s['container_executor']!r}"
        )
    if s["stop_arm"] not in STOP_ARM_POLICIES:
        raise LaunchError(
            f"{source}: settings.stop_arm must be one of {list(STOP_ARM_POLICIES)}, got {s['stop_arm']!r}"
        )
    if s["domain_id"] is None:
        env_id = os.environ.get("ROS_DOMAIN_ID", "").strip()
        s["domain_id"] = int(env_id) if env_id.isdigit() else 0
    if isinstance(s["domain_id"], bool) or not isinstance(s["domain_id"], int) or not 0 <= s["domain_id"] <= 232:
        raise LaunchError(f"{source}: settings.domain_id must be an integer in 0..232, got {s['domain_id']!r}")
    for key in ("record", "live_view", "quiet", "compose", "clean_shm"):
        if not isinstance(s[key], bool):
            raise LaunchError(f"{source}: settings.{key} must be true or false, got {s[key]!r}")
    for key in ("shutdown_timeout", "stop_arm_duration"):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise LaunchError(f"{source}: settings.{key} must be a number >= 0 (seconds), got {v!r}")
        s[key] = float(v)
    if isinstance(s["log_tail_lines"], bool) or not isinstance(s["log_tail_lines"], int) or s["log_tail_lines"] < 0:
        raise LaunchError(f"{source}: settings.log_tail_lines must be an integer >= 0")
    if not isinstance(s["record_options"], dict):
        raise LaunchError(f"{source}: settings.record_options must be a mapping")
    if s["arm_guard"] is not None and (not isinstance(s["arm_guard"], str) or not _NAME_RE.match(s["arm_guard"])):
        raise LaunchError(f"{source}: settings.arm_guard must be a node name or null, got {s['arm_guard']!r}")
    if not isinstance(s["log_dir"], str) or not s["log_dir"]:
        raise LaunchError(f"{source}: settings.log_dir must be a non-empty path")
    _validate_network_settings(s, source)
    return s


def _validate_network_settings(s: dict, source: str) -> None:
    """The settings of a robot of several computers: discovery range, static peers, the arms run here."""
    if s["discovery_range"] not in DISCOVERY_RANGES:
        raise LaunchError(
            f"{source}: settings.discovery_range must be one of {list(DISCOVERY_RANGES)}, got {s['discovery_range']!r}"
        )
    peers = s["static_peers"]
    if not isinstance(peers, list) or not all(isinstance(p, str) and p and ";" not in p for p in peers):
        raise LaunchError(f"{source}: settings.static_peers must be a list of addresses, got {peers!r}")
    local = s["local_arms"]
    if local is not None and (not isinstance(local, list) or not all(isinstance(a, str) for a in local)):
        raise LaunchError(f"{source}: settings.local_arms must be a list of arm names or null, got {local!r}")


def build_graph(raw: dict, source=None, run_dir=None, overrides=()) -> Graph:
    """Validate a raw graph mapping (after `overrides`), substitute `${...}` and return the Graph.

    `run_dir` is the value of `${run_dir}`; when None the placeholder "<run_dir>" is used (validation only).
    Programs and params files are not resolved here (see resolve_programs).
    """
    where = str(source) if source is not None else "graph"
    if not isinstance(raw, dict):
        raise LaunchError(f"{where}: the top level must be a mapping with 'settings' and 'nodes'")
    _check_keys(raw, GRAPH_KEYS, where)
    data = apply_overrides(raw, overrides)
    settings = validate_settings(data.get("settings"), where)
    nodes_raw = data.get("nodes")
    if not isinstance(nodes_raw, list) or not nodes_raw:
        raise LaunchError(f"{where}: 'nodes' must be a non-empty list")
    variables = dict(settings)
    variables["use_sim_time"] = settings["mode"] == "lockstep"
    variables["serial_device"] = settings["arm_backend"] == "serial"  # the arm controller in the loop
    variables["run_dir"] = str(run_dir) if run_dir is not None else "<run_dir>"
    variables["graph_dir"] = str(Path(source).resolve().parent) if source is not None else os.getcwd()
    variables["root"] = os.environ.get("SPRAY_ROOT", str(Path.cwd()))
    arms = robot_arms(settings["robot_geometry"], where)
    unknown = sorted(set(settings["local_arms"] or []) - set(arms))
    if unknown:
        raise LaunchError(f"{where}: settings.local_arms names no arm of the robot file: {unknown} (arms {list(arms)})")
    variables["several_arms"] = len(arms) > 1
    # the arms whose chains this launcher runs (settings.local_arms; every arm by default): what its arm guard
    # stops. '' with one arm (the root namespace's). Another computer's arm is its own launcher's and guard's:
    # stopping it from here would fight its live chain, and the crop scheduler gives its crops to the arms left.
    local_arms = [a for a in arms if a and (settings["local_arms"] is None or a in settings["local_arms"])]
    variables["arm_namespaces"] = ",".join(f"/{a}" for a in local_arms)
    nodes, disabled, seen = [], [], set()
    raw_nodes = {n.get("name"): n for n in nodes_raw if isinstance(n, dict)}
    for i, n in enumerate(nodes_raw):
        if not isinstance(n, dict):
            raise LaunchError(f"{where}: nodes[{i}] must be a mapping")
        label = f"{where}: node {n.get('name', f'#{i}')!r}"
        _check_keys(n, NODE_KEYS, label)
        per_arm = n.get("per_arm", False)
        if not isinstance(per_arm, bool):
            raise LaunchError(f"{label}: per_arm must be true or false, got {per_arm!r}")
        for arm in arms if per_arm else ("",):
            if per_arm and arm and arm not in local_arms:
                continue  # another computer's arm
            spec = _node_spec(n, {**variables, "arm": arm, "arm_namespace": f"/{arm}" if arm else ""}, label)
            if arm:  # one copy per arm, in the arm's namespace; names kept unique for logs, params and containers
                spec.namespace, spec.ros_name, spec.name = f"/{arm}", spec.name, f"{arm}_{spec.name}"
                if spec.container:
                    spec.container = f"{arm}_{spec.container}"
            _check_composable(spec, label)
            _check_local_arms(spec, n, several=len(arms) > 1, local_arms=local_arms, label=label)
            if spec.name in seen:
                raise LaunchError(f"{where}: two nodes are named {spec.name!r}")
            seen.add(spec.name)
            (nodes if spec.enabled else disabled).append(spec if spec.enabled else spec.name)
    if not nodes:
        raise LaunchError(f"{where}: every node is disabled")
    _apply_follow(nodes, raw_nodes, variables, arms, settings, Path(source) if source is not None else None, where)
    _check_backend(settings["arm_backend"], nodes, where)
    names = {n.name for n in nodes} | set(disabled)
    for n in nodes:
        if n.container in names:
            raise LaunchError(
                f"{where}: node {n.name!r}: its container {n.container!r} has the name of a node "
                "(the container is a process of its own: give it another name)"
            )
        if not settings["compose"]:
            n.container = None
    return Graph(settings=settings, nodes=nodes, source=Path(source) if source is not None else None, disabled=disabled)


def _check_local_arms(spec, raw_node: dict, several: bool, local_arms: list, label: str) -> None:
    """A node that acts on this computer's arms (`${arm_namespaces}` in its args: the arm guard) on a computer of a
    robot of several arms that runs none of them (local_arms: []) would act on the root namespace's, which no arm
    has: LaunchError, saying to disable it there."""
    if spec.enabled and several and not local_arms and "${arm_namespaces}" in str(raw_node.get("args", "")):
        raise LaunchError(
            f"{label} names this computer's arms (${{arm_namespaces}}), but it runs none "
            "(settings.local_arms is []): disable it here (--set <node>.enabled=false)"
        )


def robot_arms(robot_geometry: str, where: str) -> tuple[str, ...]:
    """The arm names of the robot file (('',): one arm in the root namespace); LaunchError for a bad file."""
    from spray_core.errors import InvalidInputError
    from spray_core.robot import RobotGeometry

    try:
        return RobotGeometry.load(robot_geometry or None).arm_names
    except InvalidInputError as exc:
        raise LaunchError(f"{where}: settings.robot_geometry: {exc}") from exc


def _check_backend(backend: str, nodes: list, where: str) -> None:
    """The simulator takes the driver's commands from the `sim` backend (or the serial device in the loop); a
    ros2_control controller is a real arm's: with the simulator running, every frame would wait for commands that
    never come. LaunchError then, before anything starts."""
    for n in nodes:  # the driver's backend is the setting's: `--set velocity_driver.backend=serial` alone would
        # leave out what the backend needs (the serial device in the loop)
        given = (n.parameters or {}).get("backend") if n.package == "spray_arm_driver" else None
        if given is not None and given != backend:
            raise LaunchError(
                f"{where}: node {n.name!r} has backend {given!r} but settings.arm_backend is {backend!r}: choose "
                f"the backend with --set arm_backend={given} (it also starts what the backend needs)"
            )
    simulators = [n.name for n in nodes if n.package == "spray_sim"]
    if backend == "ros2_control" and simulators:
        raise LaunchError(
            f"{where}: arm_backend ros2_control drives a ros2_control controller, not the simulator "
            f"({', '.join(simulators)}): disable it (--set {simulators[0]}.enabled=false) and run the robot's "
            "controller_manager (docs/HARDWARE.md), or use arm_backend sim or serial with the simulator"
        )


def _lookup(name: str, variables: dict, label: str):
    head, *rest = name.split(".")
    if head not in variables:
        raise LaunchError(f"{label}: unknown substitution ${{{name}}}; known: {', '.join(sorted(variables))}")
    value = variables[head]
    for part in rest:
        if not isinstance(value, dict) or part not in value:
            raise LaunchError(f"{label}: substitution ${{{name}}}: {part!r} not found")
        value = value[part]
    return value


def substitute(value, variables: dict, label: str = "graph"):
    """Replace `${name}` recursively in strings of value (lists and dicts walked); exact `${x}` keeps x's type."""
    if isinstance(value, str):
        whole = _VAR_RE.fullmatch(value)
        if whole:
            return copy.deepcopy(_lookup(whole.group(1), variables, label))

        def text(m):
            v = _lookup(m.group(1), variables, label)
            if isinstance(v, (dict, list)):
                raise LaunchError(
                    f"{label}: ${{{m.group(1)}}} is a {type(v).__name__}, it cannot be part of the string {value!r}"
                )
            return str(v).lower() if isinstance(v, bool) else str(v)

        return _VAR_RE.sub(text, value)
    if isinstance(value, list):
        return [substitute(v, variables, label) for v in value]
    if isinstance(value, dict):
        return {k: substitute(v, variables, label) for k, v in value.items()}
    return value


def _substitute_args(items, variables, label) -> list[str]:
    if items is None:
        return []
    if not isinstance(items, list):
        raise LaunchError(f"{label}: args must be a list")
    out = []
    for item in items:
        v = substitute(item, variables, label) if isinstance(item, str) else item
        if isinstance(v, list):
            out.extend(_arg_text(x, label) for x in v)
        else:
            out.append(_arg_text(v, label))
    return out


def _arg_text(v, label) -> str:
    if isinstance(v, dict) or v is None:
        raise LaunchError(f"{label}: an argument cannot be {v!r}")
    return str(v).lower() if isinstance(v, bool) else str(v)


def _bool(n: dict, key: str, default: bool, variables: dict, label: str) -> bool:
    v = substitute(n.get(key, default), variables, label)
    if not isinstance(v, bool):
        raise LaunchError(f"{label}: {key} must be true or false, got {v!r}")
    return v


def _node_spec(n: dict, variables: dict, label: str) -> NodeSpec:
    name = n.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise LaunchError(f"{label}: 'name' must be a ROS node name (letters, digits, _), got {name!r}")
    kinds = [k for k in ("executable", "module", "program") if n.get(k)]
    if len(kinds) != 1:
        raise LaunchError(
            f"{label}: give exactly one of 'executable' (with 'package'), 'module' or 'program' (got {kinds or 'none'})"
        )
    if "executable" in kinds and not n.get("package"):
        raise LaunchError(f"{label}: 'executable' needs 'package' (ros2_ws/install/<package>/lib/<package>/...)")
    params = substitute(n.get("parameters") or {}, variables, label)
    if not isinstance(params, dict):
        raise LaunchError(f"{label}: parameters must be a mapping name -> value")
    _check_param_values(params, label)
    pfiles = substitute(n.get("params_files") or [], variables, label)
    if isinstance(pfiles, str):
        pfiles = [pfiles]
    if not isinstance(pfiles, list) or not all(isinstance(p, str) and p for p in pfiles):
        raise LaunchError(f"{label}: params_files must be a list of paths")
    remaps = _remappings(substitute(n.get("remappings") or [], variables, label), label)
    env = substitute(n.get("env") or {}, variables, label)
    outputs = substitute(n.get("outputs") or {}, variables, label)
    for key, m in (("env", env), ("outputs", outputs)):
        if not isinstance(m, dict):
            raise LaunchError(f"{label}: {key} must be a mapping")
    return NodeSpec(
        name=name,
        package=n.get("package"),
        executable=n.get("executable"),
        module=n.get("module"),
        program=substitute(n.get("program"), variables, label),
        params_files=pfiles,
        parameters=params,
        remappings=remaps,
        args=_substitute_args(n.get("args"), variables, label),
        ros_args=_substitute_args(n.get("ros_args"), variables, label),
        env={str(k): "" if v is None else _arg_text(v, label) for k, v in env.items()},
        required=_bool(n, "required", True, variables, label),
        exit_ends_run=_bool(n, "exit_ends_run", False, variables, label),
        enabled=_bool(n, "enabled", True, variables, label),
        quiet=_bool(n, "quiet", False, variables, label),
        outputs={str(k): str(v) for k, v in outputs.items()},
        pass_ros_args=_bool(n, "pass_ros_args", True, variables, label),
        shutdown_timeout=_seconds_or_none(n, "shutdown_timeout", variables, label),
        priority=_priority(substitute(n.get("priority"), variables, label), label),
        config=_class_ref(n, "config", variables, label),
        follow=_follow(n, params, label),
        **_composition(n, variables, label),
    )


def _follow(n: dict, params: dict, label: str) -> dict:
    """The node's `follow` mapping as {own parameter: (node, parameter)}; LaunchError for a malformed one, or for
    a followed parameter also set inline (in the graph file or by --set)."""
    raw = n.get("follow") or {}
    if not isinstance(raw, dict):
        raise LaunchError(f"{label}: follow must be a mapping parameter -> <node>.<parameter>")
    out = {}
    for own, ref in raw.items():
        node, _, name = ref.partition(".") if isinstance(ref, str) else ("", "", "")
        if not isinstance(own, str) or not _NAME_RE.match(node) or not name:
            raise LaunchError(f"{label}: follow: {own!r}: {ref!r} is not <node>.<parameter>")
        if own in params:
            raise LaunchError(
                f"{label}: parameter {own!r} follows {ref} (the graph's follow): set {ref} instead, both take it"
            )
        out[own] = (node, name)
    return out


def _apply_follow(nodes: list, raw_nodes: dict, variables: dict, arms, settings: dict, source, where: str) -> None:
    """Each enabled node's followed parameters (`follow`) set inline to the values their nodes start with."""
    started: dict = {}  # node -> its parameter values

    def values_of(name: str, label: str) -> dict:
        if name not in started:
            if name not in raw_nodes:
                raise LaunchError(f"{label}: follow names {name!r}, which is no node of the graph")
            arm = arms[0]  # a per-arm node's copies differ in namespace only
            spec = _node_spec(
                raw_nodes[name], {**variables, "arm": arm, "arm_namespace": f"/{arm}" if arm else ""}, label
            )
            started[name] = node_parameter_values(Graph(settings, [spec], source), spec.name)
        return started[name]

    for spec in nodes:
        label = f"{where}: node {spec.name!r}"
        for own, (node, name) in spec.follow.items():
            values = values_of(node, label)
            if name not in values:
                raise LaunchError(f"{label}: follow: {own!r}: node {node!r} has no parameter {name!r}")
            spec.parameters[own] = copy.deepcopy(values[name])


def _class_ref(n: dict, key: str, variables: dict, label: str) -> str | None:
    v = substitute(n.get(key), variables, label)
    if v is not None and (not isinstance(v, str) or not _COMPONENT_RE.match(v)):
        raise LaunchError(f"{label}: {key} must be 'package.module:ClassName', got {v!r}")
    return v


def _seconds_or_none(n: dict, key: str, variables: dict, label: str) -> float | None:
    v = substitute(n.get(key), variables, label)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
        raise LaunchError(f"{label}: {key} must be a number >= 0 (seconds) or null, got {v!r}")
    return float(v)


PRIORITY_POLICIES = ("fifo", "rr")


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _priority(value, label: str) -> dict | None:
    """The checked `priority` of a node: None, {"nice": n} or {"policy": "fifo"|"rr", "priority": p}."""
    if value is None:
        return None
    if isinstance(value, dict) and set(value) == {"nice"}:
        if not _int(value["nice"]) or not -20 <= value["nice"] <= 19:
            raise LaunchError(f"{label}: priority.nice must be an integer in -20..19, got {value['nice']!r}")
        return {"nice": value["nice"]}
    if isinstance(value, dict) and set(value) == {"policy", "priority"}:
        if value["policy"] not in PRIORITY_POLICIES:
            raise LaunchError(
                f"{label}: priority.policy must be one of {list(PRIORITY_POLICIES)}, got {value['policy']!r}"
            )
        if not _int(value["priority"]) or not 1 <= value["priority"] <= 99:
            raise LaunchError(
                f"{label}: priority.priority (real time) must be an integer in 1..99, got {value['priority']!r}"
            )
        return {"policy": value["policy"], "priority": value["priority"]}
    raise LaunchError(f"{label}: priority must be {{nice: N}} or {{policy: fifo|rr, priority: P}}, got {value!r}")


def priority_rank(priority: dict | None) -> int:
    """Orders priorities, higher first: real time (100 + P) above any nice value (-nice), none (0) = nice 0."""
    if not priority:
        return 0
    if "nice" in priority:
        return -priority["nice"]
    return 100 + priority["priority"]


def highest_priority(priorities) -> dict | None:
    """The highest of several nodes' priorities (a container's), None when none asks for one."""
    given = [p for p in priorities if p]
    return max(given, key=priority_rank) if given else None


def _composition(n: dict, variables: dict, label: str) -> dict:
    """`component` and `container` of a node, checked: a container needs the node's class and a ROS node."""
    component = _class_ref(n, "component", variables, label)
    container = substitute(n.get("container"), variables, label)
    if container is None:
        return {"component": component, "container": None}
    if not isinstance(container, str) or not _NAME_RE.match(container):
        raise LaunchError(f"{label}: container must be a name (letters, digits, _), got {container!r}")
    if component is None:
        raise LaunchError(f"{label}: container {container!r} needs the node's 'component' (module:Class)")
    return {"component": component, "container": container}


def _check_composable(spec: NodeSpec, label: str) -> None:
    if spec.container is None:
        return
    for key, bad in (
        ("args", bool(spec.args)),
        ("exit_ends_run", spec.exit_ends_run),
        ("pass_ros_args: false", not spec.pass_ros_args),
    ):
        if bad:
            raise LaunchError(
                f"{label}: a node in a container cannot set {key} (it is no program of its own; "
                "--set compose=false runs it alone)"
            )


def _check_param_values(params: dict, label: str, prefix: str = "") -> None:
    for k, v in params.items():
        if not isinstance(k, str) or not k:
            raise LaunchError(f"{label}: parameter name {k!r} must be a non-empty string")
        if isinstance(v, dict):
            _check_param_values(v, label, f"{prefix}{k}.")
        elif v is None:
            raise LaunchError(f"{label}: parameter {prefix}{k} has no value (null)")
        elif isinstance(v, list):
            kinds = {type(x) for x in v}
            if len(kinds) > 1 and kinds != {int, float}:
                raise LaunchError(f"{label}: parameter {prefix}{k}: a ROS array holds one type, got {v!r}")
            if any(isinstance(x, (dict, list)) or x is None for x in v):
                raise LaunchError(f"{label}: parameter {prefix}{k}: a ROS array holds scalars, got {v!r}")


def _remappings(value, label: str) -> list:
    if isinstance(value, dict):
        pairs = list(value.items())
    elif isinstance(value, list):
        pairs = []
        for item in value:
            if not isinstance(item, str) or ":=" not in item:
                raise LaunchError(f"{label}: remapping {item!r} must be 'from:=to' (or use a mapping)")
            a, b = item.split(":=", 1)
            pairs.append((a, b))
    else:
        raise LaunchError(f"{label}: remappings must be a mapping from -> to or a list of 'from:=to'")
    for a, b in pairs:
        if not isinstance(a, str) or not isinstance(b, str) or not a or not b:
            raise LaunchError(f"{label}: remapping {a!r} -> {b!r}: both sides must be names")
    return [(a, b) for a, b in pairs]


# ------------------------------------------------------------------------------- programs and files
def default_install_dirs(settings: dict) -> list[Path]:
    """Where colcon install prefixes are looked for: settings.install_dir, $SPRAY_ROOT/ros2_ws/install."""
    dirs = []
    if settings.get("install_dir"):
        dirs.append(Path(settings["install_dir"]))
    root = os.environ.get("SPRAY_ROOT")
    if root:
        dirs.append(Path(root) / "ros2_ws" / "install")
    return dirs


def package_prefixes(package: str, settings: dict, ament_prefix_path: str | None = None) -> list[Path]:
    """Install prefixes that hold the package, by the ament index marker
    (`<prefix>/share/ament_index/resource_index/packages/<package>`), like ament_index_python: first
    `<install_dir>/<package>` (colcon's isolated layout) and `<install_dir>` (merged), then AMENT_PREFIX_PATH."""
    cands = []
    for d in default_install_dirs(settings):
        cands += [d / package, d]
    if ament_prefix_path is None:
        ament_prefix_path = os.environ.get("AMENT_PREFIX_PATH", "")
    cands += [Path(p) for p in filter(None, ament_prefix_path.split(os.pathsep))]
    seen, out = set(), []
    for p in cands:
        marker = p / "share" / "ament_index" / "resource_index" / "packages" / package
        if str(p) not in seen and marker.is_file():
            out.append(p)
        seen.add(str(p))
    return out


def find_executable(package: str, executable: str, settings: dict, ament_prefix_path: str | None = None) -> Path:
    """colcon's `<prefix>/lib/<package>/<executable>`; LaunchError naming package, script and what was found."""
    prefixes = package_prefixes(package, settings, ament_prefix_path)
    if not prefixes:
        raise LaunchError(
            f"package {package!r} is not installed (no ament index entry in the install dir or "
            f"AMENT_PREFIX_PATH), so its executable {executable!r} cannot run; "
            f"is it written and built (make setup)?"
        )
    found = []
    for prefix in prefixes:
        cand = prefix / "lib" / package / executable
        if cand.is_file() and os.access(cand, os.X_OK):
            return cand
        if cand.parent.is_dir():
            found += sorted(x.name for x in cand.parent.iterdir() if x.is_file())
    raise LaunchError(
        f"package {package!r} has no executable {executable!r} "
        f"(looked for {', '.join(str(p / 'lib' / package / executable) for p in prefixes)}; "
        f"it has: {', '.join(dict.fromkeys(found)) or 'none'}); is the console script written and "
        f"the workspace rebuilt (make setup)?"
    )


def resolve_params_file(ref: str, settings: dict, graph_dir: Path, ament_prefix_path: str | None = None) -> Path:
    """`pkg://<package>/<path>` in the package's share folder, an absolute path, or a path relative to the
    graph file's folder. LaunchError when it does not exist."""
    if ref.startswith("pkg://"):
        package, _, rel = ref[len("pkg://") :].partition("/")
        if not package or not rel:
            raise LaunchError(f"params file {ref!r}: expected pkg://<package>/<path>")
        tried = []
        for prefix in package_prefixes(package, settings, ament_prefix_path):
            cand = prefix / "share" / package / rel
            tried.append(str(cand))
            if cand.is_file():
                return cand
        raise LaunchError(f"params file {ref!r} not found (looked in: {', '.join(tried) or 'nowhere'})")
    p = Path(ref).expanduser()
    if not p.is_absolute():
        p = graph_dir / p
    if not p.is_file():
        raise LaunchError(f"params file {ref!r} not found ({p})")
    return p


@dataclass
class ResolvedNode:
    spec: NodeSpec
    program: list  # argv before the program's own args
    params_files: list  # [Path]


def resolve_programs(graph: Graph, ament_prefix_path: str | None = None) -> list[ResolvedNode]:
    """Resolve every node's program and params files; one LaunchError listing every problem (nothing started)."""
    python = graph.settings.get("python") or sys.executable
    graph_dir = graph.source.resolve().parent if graph.source is not None else Path.cwd()
    out, errors = [], []
    for n in graph.nodes:
        try:
            if n.executable:
                program = [str(find_executable(n.package, n.executable, graph.settings, ament_prefix_path))]
            elif n.module:
                program = [python, "-m", n.module]
            else:
                path = Path(n.program).expanduser()
                if not path.is_absolute():
                    path = graph_dir / path
                if not path.is_file():
                    raise LaunchError(f"program {n.program!r} not found ({path})")
                program = [python, str(path)]
            files = [resolve_params_file(f, graph.settings, graph_dir, ament_prefix_path) for f in n.params_files]
            if n.namespace and n.pass_ros_args:
                # a params file's `planner:` entry is the root namespace's (rcl matches the fully qualified name):
                # a per-arm copy gets its files' values in its generated file instead, under its own name
                merged: dict = {}
                for f in files:
                    merged.update(params_file_values(f, n.node_name, required=False))
                merged.update(flatten_parameters(n.parameters))
                # as the generated file would: the node's own use_sim_time, else the mode's (over the files')
                merged["use_sim_time"] = n.parameters.get("use_sim_time", graph.use_sim_time)
                n, files = dataclasses.replace(n, parameters=merged), []
            out.append(ResolvedNode(n, program, files))
        except LaunchError as exc:
            errors.append(f"node {n.name!r}: {exc}")
    if errors:
        raise LaunchError("cannot start the graph:\n  " + "\n  ".join(errors))
    return out


# --------------------------------------------------------------------------- params and command line
def node_parameters(spec: NodeSpec, use_sim_time: bool) -> dict:
    """The inline parameters of a node plus use_sim_time (derived from the mode unless the node sets it)."""
    params = copy.deepcopy(spec.parameters)
    params.setdefault("use_sim_time", use_sim_time)
    return params


def params_document(spec: NodeSpec, use_sim_time: bool) -> dict:
    """The generated params file's content, standard ROS 2 layout: {node_name: {ros__parameters: {...}}} (a
    per-arm copy: keyed by its fully qualified name, /arm_rear/planner)."""
    key = spec.fully_qualified_name if spec.namespace else spec.name
    return {key: {"ros__parameters": node_parameters(spec, use_sim_time)}}


def write_params_file(spec: NodeSpec, use_sim_time: bool, directory) -> Path:
    """Write `<directory>/<node>.params.yaml` and return its path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{spec.name}.params.yaml"
    header = f"# Generated by spray_launch for node {spec.name}: inline parameters of the graph file.\n"
    path.write_text(header + yaml.safe_dump(params_document(spec, use_sim_time), sort_keys=False))
    return path


def node_parameter_values(graph: Graph, node_name: str, ament_prefix_path: str | None = None) -> dict:
    """The parameter values node `node_name` starts with, merged as rcl merges its command line (`command_line`):
    its params files in order (in each, the `/**` entry, then the node's own), then the generated params file (the
    inline parameters with use_sim_time, read back from YAML as the node reads the file), then the
    `--params-file` and `-p name:=value` items of its `ros_args`, in order; nested mappings flattened to dotted
    names (`segmentation.scale`). A file without an entry for the node adds nothing, as in rcl. Plain YAML, no
    rclpy: what the closed loop builds the nodes' typed configurations from. LaunchError for a missing file."""
    try:
        spec = graph.node(node_name)
    except KeyError:
        raise LaunchError(
            f"the graph has no (enabled) node {node_name!r}: {', '.join(n.name for n in graph.nodes)}"
        ) from None
    if not spec.pass_ros_args:
        raise LaunchError(f"node {node_name!r} gets no ROS arguments (pass_ros_args: false), so no parameters")
    graph_dir = graph.source.resolve().parent if graph.source is not None else Path.cwd()

    def from_file(path) -> dict:
        try:
            return params_file_values(path, spec.node_name, required=False)
        except ConfigError as exc:
            raise LaunchError(f"node {node_name!r}: {exc}") from exc

    values: dict = {}
    for ref in spec.params_files:
        values.update(from_file(resolve_params_file(ref, graph.settings, graph_dir, ament_prefix_path)))
    generated = yaml.safe_load(yaml.safe_dump(params_document(spec, graph.use_sim_time), sort_keys=False))
    values.update(flatten_parameters(next(iter(generated.values()))["ros__parameters"] or {}))
    args = spec.ros_args
    for i, arg in enumerate(args[:-1]):
        if arg == "--params-file":
            values.update(from_file(resolve_params_file(args[i + 1], graph.settings, graph_dir, ament_prefix_path)))
        elif arg in ("-p", "--param"):
            rule, sep, text = args[i + 1].partition(":=")
            if not sep:
                raise LaunchError(f"node {node_name!r}: ros_args {arg} {args[i + 1]!r} is not name:=value")
            target, _, name = rule.rpartition(":")  # `node:name:=value` is for that node only
            if not target or target.strip("/") in (spec.node_name, spec.fully_qualified_name.strip("/")):
                values[name] = yaml.safe_load(text) if text.strip() else ""
    return values


def command_line(node: ResolvedNode, generated_params: Path | None) -> list[str]:
    """argv of a node: program, its args, then --ros-args with the params files (the graph's files first, the
    generated one last so inline parameters win), the node name, remappings and extra ros_args."""
    spec = node.spec
    if not spec.pass_ros_args:  # not a ROS program: its own arguments only
        return [*node.program, *spec.args]
    argv = [*node.program, *spec.args, "--ros-args", "-r", f"__node:={spec.node_name}"]
    if spec.namespace:
        argv += ["-r", f"__ns:={spec.namespace}"]
    for f in node.params_files:
        argv += ["--params-file", str(f)]
    if generated_params is not None:
        argv += ["--params-file", str(generated_params)]
    for a, b in spec.remappings:
        argv += ["-r", f"{a}:={b}"]
    argv += spec.ros_args
    return argv


# ----------------------------------------------------------------------------------------- containers
@dataclass
class Process:
    """One process of the graph: a node alone, or a container of several (`members`, in graph order)."""

    name: str
    members: list  # [ResolvedNode]
    container: bool


def group_processes(resolved: list) -> list[Process]:
    """The graph's processes in start order: each node alone, except the nodes naming the same container, which
    make one process at the place of its first member."""
    out, by_name = [], {}
    for node in resolved:
        c = node.spec.container
        if c is None:
            out.append(Process(node.spec.name, [node], False))
        elif c in by_name:
            by_name[c].members.append(node)
        else:
            by_name[c] = Process(c, [node], True)
            out.append(by_name[c])
    return out


def component_ros_args(node: ResolvedNode, generated_params: Path | None) -> list[str]:
    """The ROS arguments a composed node gets as its own (`Node(cli_args=...)`): the very `--ros-args ...` part of
    the command line it would have alone, so both ways give it the same name, parameters and remappings."""
    argv = command_line(node, generated_params)
    return argv[argv.index("--ros-args") :]


def container_document(process: Process, generated_params: dict, executor: str = "single_threaded") -> dict:
    """The container's spec file: its name, executor and, per member, the node name, component class and ROS
    arguments. `generated_params`: node name -> its generated params file."""
    return {
        "container": process.name,
        "executor": executor,
        "components": [
            {
                "name": m.spec.name,
                "component": m.spec.component,
                "ros_args": component_ros_args(m, generated_params.get(m.spec.name)),
            }
            for m in process.members
        ],
    }


def merged_env(process: Process) -> dict:
    """The members' `env`, merged; LaunchError when two members set one variable differently."""
    env, owner = {}, {}
    for m in process.members:
        for k, v in m.spec.env.items():
            if k in env and env[k] != v:
                raise LaunchError(
                    f"container {process.name!r}: nodes {owner[k]!r} and {m.spec.name!r} set "
                    f"{k} differently ({env[k]!r}, {v!r}); one process has one environment"
                )
            env[k], owner[k] = v, m.spec.name
    return env
