"""Every node's parameters checked against its typed configuration before anything starts (no rclpy).

rcl drops a mistyped value silently when an earlier params file typed the parameter (`--set
simulator.num_leaves=four` after sim.yaml's `num_leaves: 0`), and a node reports an unknown parameter only in its
own log; here both fail on the launcher's console, every problem of every node in one error:

    validate_parameters(graph)       # LaunchError listing each bad key; returns the warnings

Which configuration class a node has: the node entry's `config: package.module:Class` if it gives one, else
`CONFIG_CLASSES` by its `package/executable` (or `module`). The classes are imported only here, when a graph is
checked (spray_launch imports no node package at module level). A node with parameters but no known class is a
warning, not an error: the node still checks its parameters itself at start (`declare_config`,
`check_unknown_parameters`), and a node added to a graph is not refused for want of an entry here.
"""

from __future__ import annotations

import difflib
import importlib

from spray_core.config import ConfigError, Setting, describe, from_values

from .graph import Graph, LaunchError, node_parameter_values

# The node programs whose typed configuration the launcher knows: "package/executable" (or the `module` of a
# `python -m` node) -> "module:Class" (a config module: no rclpy).
CONFIG_CLASSES = {
    "spray_sim/simulator": "spray_sim.config:SimulatorConfig",
    "spray_arm_driver/velocity_driver": "spray_arm_driver.config:DriverNodeConfig",
    "spray_planner/planner": "spray_planner.config:PlannerConfig",
    "spray_planner/crop_scheduler": "spray_planner.config:CropSchedulerConfig",
    "spray_perception/moment_extractor": "spray_perception.config:MomentExtractorConfig",
    "spray_perception/scene_localizer": "spray_perception.config:SceneLocalizerConfig",
    "spray_eval/spray_evaluator": "spray_eval.config:EvaluatorConfig",
    "spray_description/state_publisher": "spray_description.config:StatePublisherConfig",
    "spray_live_view/live_view": "spray_live_view.config:LiveViewConfig",
}
# Parameters rclpy declares on every node itself (not settings of a configuration).
RCL_PARAMETERS = ("use_sim_time", "start_type_description_service")


def config_reference(spec) -> str | None:
    """The "module:Class" of a node's configuration, or None when the launcher knows none."""
    if getattr(spec, "config", None):
        return spec.config
    key = f"{spec.package}/{spec.executable}" if spec.executable else spec.module
    return CONFIG_CLASSES.get(key) if key else None


def load_config_class(ref: str) -> type:
    module, _, name = ref.partition(":")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise LaunchError(f"configuration class {ref!r} cannot be loaded: {exc}") from exc
    try:
        describe(cls)
    except ConfigError as exc:
        raise LaunchError(f"configuration class {ref!r} is not a typed configuration: {exc}") from exc
    return cls


def expectation(s: Setting) -> str:
    """What a setting takes, e.g. "num_leaves: int in [0, 10000], default 0; leaves in the row"."""
    kind = s.type.__name__ if s.item_type is None else f"list of {s.item_type.__name__}"
    unit = f" {s.unit}" if s.unit else ""
    bound = f" in [{s.range[0]}, {s.range[1]}]{unit}" if s.range else ""
    if s.choices:
        bound = f", one of {list(s.choices)}"
    return f"{s.name}: {kind}{bound}, default {s.default!r}; {s.description}"


def check_values(cls: type, values: dict, where: str) -> list[str]:
    """Every problem of a node's merged parameter values against its configuration class: an unknown key (with
    the close names), a wrong type, a value out of range or not among the choices (each with what the setting
    takes), then the class's own checks. [] when the node would start with these values."""
    settings = {s.name: s for s in describe(cls)}
    errors = []
    for key, value in values.items():
        if key in RCL_PARAMETERS:
            continue
        s = settings.get(key)
        if s is None:
            close = difflib.get_close_matches(str(key), list(settings), n=3, cutoff=0.6)
            hint = f"did you mean {' or '.join(map(repr, close))}?" if close else f"it has {', '.join(settings)}"
            errors.append(f"{where}: unknown parameter {key!r} ({cls.__name__}; {hint})")
            continue
        try:
            s.check(value, where)
        except ConfigError as exc:
            errors.append(f"{exc} ({expectation(s)})")
    if not errors:  # the cross-field rules of the class (`__post_init__`)
        try:
            from_values(cls, values, where=where, ignore=RCL_PARAMETERS)
        except ConfigError as exc:
            errors.append(str(exc))
    return errors


def validate_parameters(graph: Graph, ament_prefix_path: str | None = None) -> list[str]:
    """Check every enabled node's parameters (`node_parameter_values`: params files, inline parameters and
    `--set` overrides, ros_args, merged as rcl merges them) against its configuration class. Raises one
    LaunchError listing every problem of every node; returns the warnings (nodes with parameters whose
    configuration the launcher does not know)."""
    errors, warnings = [], []
    where_file = graph.source.name if graph.source is not None else "graph"
    for spec in graph.nodes:
        if not spec.pass_ros_args:  # no ROS program: no parameters
            continue
        ref = config_reference(spec)
        values = node_parameter_values(graph, spec.name, ament_prefix_path)
        if ref is None:
            own = sorted(k for k in values if k not in RCL_PARAMETERS)
            if own:
                warnings.append(
                    f"node {spec.name!r}: no typed configuration known to the launcher (give the node entry "
                    f"`config: package.module:Class`, or add it to spray_launch.validation.CONFIG_CLASSES), so its "
                    f"parameters are not checked before the start: {', '.join(own)}"
                )
            continue
        try:
            cls = load_config_class(ref)
        except LaunchError as exc:
            errors.append(f"node {spec.name!r}: {exc}")
            continue
        errors += check_values(cls, values, f"node {spec.name!r} of {where_file}")
    if errors:
        raise LaunchError("invalid node parameters (nothing started):\n  " + "\n  ".join(errors))
    return warnings
