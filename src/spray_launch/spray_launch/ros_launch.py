"""The stock ROS 2 bring-up: `ros2 launch spray_launch spray_run.launch.py` (launch/spray_run.launch.py).

    ros2 launch spray_launch spray_run.launch.py                       # lockstep, potential_field, sim, recorded
    ros2 launch spray_launch spray_run.launch.py mode:=realtime method:=baseline record:=false
    ros2 launch spray_launch spray_run.launch.py backend:=serial

The launch description is built at launch time from the project's graph file (`spray_run.yaml`, through
spray_launch.graph, the same code as the project's launcher), so both start the same nodes with the same params
files, inline parameters (the generated `<run_dir>/params/<node>.params.yaml`), remappings and arguments:
- a node with `package`/`executable` is a launch_ros Node (`-r __node:=<name>`, `--params-file` each of its files
  then the generated one, `-r from:=to`, its ros_args); `module`/`program` nodes an ExecuteProcess of the
  launcher's own command line;
- a container (settings.compose) is spray_launch's `container` on the spec file the launcher writes;
- the recorder (spray_bag's `record`) becomes `ros2 bag record -s mcap` of the same topics into the same
  `${run_dir}/bag`; the simulator then waits for rosbag2's recorder node and not for spray_bag's progress topic
  (which rosbag2 does not publish);
- every process goes through the launcher's exec wrapper (spray_launch/child.py, as `prefix`): the node's
  scheduling `priority`, a death signal when `ros2 launch` dies, the arm guard's SIGUSR1 blocked until it waits;
- a required process that exits while the launch is not shutting down triggers the arm guard (SIGUSR1: zero
  joint velocities, nozzle closed) and shuts the launch down; a node with `exit_ends_run` (the simulator) ends it
  normally with code 0; others are reported.
What the stock launch lacks against the project's launcher: its supervision details (death seen within a ms,
the stop latency report, the final sweep of process groups) and spray_bag's compressed images.

`launch` and `launch_ros` are imported only when the description is generated (they are not installable from
PyPI; tests/unit/test_ros_launch.py generates it under stand-ins of both).
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from spray_core.methods import METHODS

from .cli import DEFAULT_GRAPH, prepare_run
from .graph import (
    MODES,
    Graph,
    LaunchError,
    Process,
    ResolvedNode,
    command_line,
    group_processes,
    highest_priority,
    merged_env,
    resolve_programs,
    write_params_file,
)
from .supervisor import GUARD_TRIGGER, wrapper_command, write_container_spec

DRIVER_NODE = "velocity_driver"  # the graph's driver: its `backend` parameter is the graph's `arm_backend` setting
RECORDER = ("spray_bag", "record")  # (package, executable) of the recorder that `ros2 bag record` replaces
ROS2_BAG_NODE = "rosbag2_recorder"  # the node name of `ros2 bag record`
BOOLS = ("true", "false")


def driver_backends() -> tuple:
    """The driver's backends (its `backend` parameter's choices; spray_arm_driver.config, no rclpy)."""
    from spray_arm_driver.config import BACKENDS

    return tuple(BACKENDS)


def launch_arguments() -> list[tuple]:
    """(name, default, choices or None, description) of each launch argument."""
    return [
        ("mode", "lockstep", MODES, "lockstep (the simulator's clock, waits for the graph) or realtime"),
        ("method", "potential_field", tuple(METHODS), "the planner's servo method"),
        ("backend", "sim", driver_backends(), f"where the {DRIVER_NODE}'s joint commands go"),
        ("record", "true", BOOLS, "record the run with `ros2 bag record -s mcap` into <run_dir>/bag"),
        ("graph", DEFAULT_GRAPH, None, "the graph file: a path, or a name in spray_launch's config folder"),
        ("overrides", "", None, "more of the launcher's --set KEY=VALUE, space separated"),
    ]


def run_overrides(configurations: dict) -> list[str]:
    """The launcher's `--set` overrides for the launch arguments' values (LaunchError for a bad one)."""
    values = {name: configurations.get(name, default) for name, default, _, _ in launch_arguments()}
    for name, _, choices, _ in launch_arguments():
        if choices is not None and values[name] not in choices:
            raise LaunchError(f"launch argument {name}:={values[name]!r}: one of {', '.join(choices)}")
    try:
        extra = shlex.split(values["overrides"])
    except ValueError as exc:
        raise LaunchError(f"launch argument overrides:={values['overrides']!r}: {exc}") from exc
    return [
        f"mode={values['mode']}",
        f"method={values['method']}",
        f"record={values['record']}",
        f"arm_backend={values['backend']}",  # the driver's backend and what comes with it (serial: the device)
        *extra,
    ]


def ros2_bag_topic_args(args: list) -> list[str]:
    """The topic selection of spray_bag record's options (`settings.record_options.args`) in `ros2 bag record`'s
    words: topics, `--topics`, `-a/--all`, `--include-hidden-topics` the same; spray_bag's `-e/--exclude REGEX`
    is rosbag2's `--exclude-regex` (its `-e` is the include regex). Anything else: LaunchError."""
    out, i = [], 0
    while i < len(args):
        a = args[i]
        if a in ("-a", "--all", "--include-hidden-topics", "--topics") or not a.startswith("-"):
            out.append(a)
        elif a in ("-e", "--exclude") and i + 1 < len(args):
            out += ["--exclude-regex", args[i + 1]]
            i += 1
        else:
            raise LaunchError(f"record_options.args: {a!r} has no `ros2 bag record` equivalent here")
        i += 1
    return out


def is_recorder(node: ResolvedNode) -> bool:
    return (node.spec.package, node.spec.executable) == RECORDER


def recorder_overrides(raw: dict) -> list[str]:
    """With `ros2 bag record` the simulator waits for rosbag2's node before its first frame, and not for the
    progress topic spray_bag publishes after each frame (rosbag2 has none)."""
    return [
        f"{n['name']}.{key}={value}"
        for n in raw.get("nodes") or []
        if isinstance(n, dict) and (n.get("package"), n.get("executable")) == ("spray_sim", "simulator")
        for key, value in (("recorder_node", ROS2_BAG_NODE), ("lockstep_wait_for_recorder", "false"))
    ]


def prefix(priority, parent: int, guard: bool = False) -> str:
    """The exec wrapper (child.py) as a launch `prefix`: priority, death signal, the guard's SIGUSR1 blocked."""
    signal_name = GUARD_TRIGGER.name[3:]
    argv = wrapper_command(
        [],
        parent,
        death_signal=signal_name if guard else "TERM",
        priority=priority,
        block=signal_name if guard else None,
    )
    return shlex.join(argv)


class _Builder:
    """Turns the prepared graph into launch actions (launch and launch_ros imported by the caller)."""

    def __init__(self, graph: Graph, run_dir: Path, launch, launch_ros):
        self.graph, self.run_dir, self.s = graph, Path(run_dir), graph.settings
        self.launch, self.launch_ros = launch, launch_ros
        self.parent = os.getpid()  # the `ros2 launch` process: the wrapper's death signal and parent check
        self.guard_action = None

    def timeouts(self, spec_timeout) -> dict:
        t = spec_timeout if spec_timeout is not None else self.s["shutdown_timeout"]
        return {"sigterm_timeout": str(t), "sigkill_timeout": str(t)}

    def on_exit(self, name: str, required: bool, exit_ends_run: bool):
        """The process's exit handler: end the run, stop the arm and end it, or report."""
        la = self.launch

        def handler(event, context):
            if context.is_shutdown:
                return None
            code = event.returncode
            if exit_ends_run and code == 0:
                actions = [la.actions.LogInfo(msg=f"{name} finished: the run is complete")]
                if self.s["stop_arm"] == "always":
                    actions += self.stop_arm()
                return [*actions, la.actions.Shutdown(reason=f"{name} finished")]
            if not required:
                return [la.actions.LogInfo(msg=f"{name} (not required) exited with code {code}; the run goes on")]
            actions = self.stop_arm() if self.s["stop_arm"] != "never" else []
            return [*actions, la.actions.Shutdown(reason=f"required {name} exited with code {code}")]

        return handler

    def stop_arm(self) -> list:
        if self.guard_action is None:
            return []
        la = self.launch
        event = la.events.process.SignalProcess(
            signal_number=GUARD_TRIGGER, process_matcher=la.events.matches_action(self.guard_action)
        )
        return [la.actions.LogInfo(msg="stopping the arm (arm guard)"), la.actions.EmitEvent(event=event)]

    def process_action(self, proc: Process, params: dict):
        if proc.container:
            return self.container_action(proc, params)
        node = proc.members[0]
        spec = node.spec
        if is_recorder(node):
            return self.bag_action(node)
        guard = spec.name == self.s["arm_guard"]
        common = {
            "name": spec.node_name if spec.executable and spec.pass_ros_args else spec.name,
            "output": "screen",
            "additional_env": dict(spec.env),
            "prefix": prefix(spec.priority, self.parent, guard),
            "on_exit": self.on_exit(spec.name, spec.required, spec.exit_ends_run),
            **self.timeouts(spec.shutdown_timeout),
        }
        if spec.executable and spec.pass_ros_args:
            action = self.launch_ros.actions.Node(
                package=spec.package,
                executable=spec.executable,
                namespace=spec.namespace or None,  # a per-arm copy: its arm's (its name is then spec.node_name)
                arguments=list(spec.args),
                parameters=[str(f) for f in node.params_files] + [str(params[spec.name])],
                remappings=list(spec.remappings),
                ros_arguments=list(spec.ros_args),
                **common,
            )
        else:
            action = self.launch.actions.ExecuteProcess(
                cmd=command_line(node, params[spec.name] if spec.pass_ros_args else None), **common
            )
        if guard:
            self.guard_action = action
        return action

    def container_action(self, proc: Process, params: dict):
        spec_file = write_container_spec(proc, params, self.s["container_executor"], self.run_dir / "params")
        specs = [m.spec for m in proc.members]
        timeouts = [s.shutdown_timeout for s in specs if s.shutdown_timeout is not None]
        exe = self.launch_ros.substitutions.ExecutableInPackage(executable="container", package="spray_launch")
        return self.launch.actions.ExecuteProcess(
            cmd=[exe, str(spec_file)],
            name=proc.name,
            output="screen",
            additional_env=merged_env(proc),
            prefix=prefix(highest_priority(s.priority for s in specs), self.parent),
            on_exit=self.on_exit(proc.name, any(s.required for s in specs), False),
            **self.timeouts(max(timeouts) if timeouts else None),
        )

    def bag_action(self, node: ResolvedNode):
        spec = node.spec
        bag = spec.outputs.get("bag", str(self.run_dir / "bag"))
        topics = ros2_bag_topic_args(list(self.s["record_options"].get("args", ["--all"])))
        return self.launch.actions.ExecuteProcess(
            cmd=["ros2", "bag", "record", "-s", "mcap", "-o", bag, *topics],
            name=spec.name,
            output="screen",
            prefix=prefix(spec.priority, self.parent),
            on_exit=self.on_exit(spec.name, spec.required, False),
            **self.timeouts(spec.shutdown_timeout),
        )

    def actions(self) -> list:
        resolved = resolve_programs(self.graph)
        params = {
            n.spec.name: write_params_file(n.spec, self.graph.use_sim_time, self.run_dir / "params") for n in resolved
        }
        la = self.launch
        env = [
            la.actions.SetEnvironmentVariable("ROS_DOMAIN_ID", str(self.s["domain_id"])),
            # the graph file's range (LOCALHOST by default; a robot of several computers sets SUBNET and its peers)
            la.actions.SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", self.s["discovery_range"]),
        ]
        # the graph file's peers and no others: one inherited from the shell that launched is dropped
        if self.s["static_peers"]:
            env.append(la.actions.SetEnvironmentVariable("ROS_STATIC_PEERS", ";".join(self.s["static_peers"])))
        else:
            env.append(la.actions.UnsetEnvironmentVariable("ROS_STATIC_PEERS"))
        profile = fastdds_profile()
        if profile:
            env.append(la.actions.SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile))
        procs = group_processes(resolved)
        built = [self.process_action(p, params) for p in procs]  # the handlers find the guard's when they run
        info = la.actions.LogInfo(
            msg=f"spray graph {self.graph.source}: mode {self.s['mode']}, method {self.s['method']}, "
            f"record {self.s['record']}, run directory {self.run_dir}"
        )
        return [*env, info, *built]


def fastdds_profile() -> str | None:
    """The shipped Fast DDS profile (32 MiB shared memory: camera frames without loss), unless one is set."""
    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return None
    from .graph import package_prefixes

    for p in package_prefixes("spray_core", {}):
        f = p / "share" / "spray_core" / "config" / "fastdds_profile.xml"
        if f.is_file():
            return str(f)
    return None


def launch_setup(context, *args, **kwargs) -> list:
    """OpaqueFunction body: the graph file with the launch arguments' overrides, checked, a new run directory,
    the actions (a bad argument, override or parameter: RuntimeError naming it, nothing started)."""
    import launch
    import launch_ros

    configurations = dict(context.launch_configurations)
    try:
        path, graph, run_dir, warnings = prepare_run(
            configurations.get("graph", DEFAULT_GRAPH),
            run_overrides(configurations),
            extra=lambda raw, checked: recorder_overrides(raw) if checked.settings["record"] else [],
        )
        actions = _Builder(graph, run_dir, launch, launch_ros).actions()
    except LaunchError as exc:
        raise RuntimeError(f"spray_run.launch.py: {exc}") from exc
    return [launch.actions.LogInfo(msg=f"WARNING: {w}") for w in warnings] + actions


def generate_launch_description():
    import launch
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    declared = []
    for name, default, choices, description in launch_arguments():
        kwargs = {"default_value": default, "description": description}
        if choices is not None:
            kwargs["choices"] = list(choices)
        declared.append(DeclareLaunchArgument(name, **kwargs))
    return launch.LaunchDescription([*declared, OpaqueFunction(function=launch_setup)])
