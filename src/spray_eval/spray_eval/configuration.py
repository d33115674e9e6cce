"""The shipped configuration of the nodes the closed loop stands in for, resolved from the graph file as the
launcher would start them (no rclpy).

    configs = resolve(["planner.servo_gain=12"])      # the launcher's --set syntax
    configs.planner.task.servo_gain                   # 12.0
    closed_loop.run(LoopConfig(seed=1), configs)

`resolve` builds the shipped graph (`spray_launch/config/spray_run.yaml`, lockstep) with the overrides, takes each
node's parameter values exactly as rcl would merge them from its command line
(`spray_launch.graph.node_parameter_values`: its params files, then the generated inline params) and builds its
typed configuration with `spray_core.config.from_values`, the function the nodes' `declare_config` uses: the graph
and the closed loop cannot run with different values (tests/integration/test_configuration.py builds the real
nodes and compares). Every mistake fails here, before anything runs: a misspelt key (`planner.servo_gian=12`: the
planner has no such setting), a wrong type, a value out of range, a node or setting the graph does not know.

Decisions:
- The closed loop is the lockstep latency model: a graph in realtime mode (`--set mode=realtime`) is refused.
- The result (`NodeConfigs`) is plain frozen dataclasses, picklable: the benchmark resolves once in its parent
  process and hands it to its workers.
- `${run_dir}` (the evaluator's output_dir) is "<run_dir>" unless given: the closed loop writes no results.json.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path

from spray_arm_driver.config import DriverNodeConfig
from spray_core.config import ConfigError, from_values, to_values
from spray_launch.cli import DEFAULT_GRAPH, find_graph
from spray_launch.graph import build_graph, load_graph_file, node_parameter_values
from spray_launch.validation import RCL_PARAMETERS  # rclpy's own parameters on every node
from spray_perception.config import MomentExtractorConfig, SceneLocalizerConfig
from spray_planner.config import CropSchedulerConfig, PlannerConfig
from spray_sim.config import SimulatorConfig

from .config import EvaluatorConfig

# The graph's nodes the closed loop stands in for, and their configuration classes (the ones the nodes declare).
NODE_CONFIGS = {
    "simulator": SimulatorConfig,
    "moment_extractor": MomentExtractorConfig,
    "scene_localizer": SceneLocalizerConfig,
    "planner": PlannerConfig,
    "velocity_driver": DriverNodeConfig,
    "evaluator": EvaluatorConfig,
    "crop_scheduler": CropSchedulerConfig,
}
# nodes the graph leaves out unless it needs them (the crop scheduler: several arms only); left out, their defaults
OPTIONAL_NODES = ("crop_scheduler",)


@dataclass(frozen=True)
class NodeConfigs:
    """Each node's typed configuration, as the shipped graph with `overrides` starts it."""

    simulator: SimulatorConfig
    moment_extractor: MomentExtractorConfig
    scene_localizer: SceneLocalizerConfig
    planner: PlannerConfig
    velocity_driver: DriverNodeConfig
    evaluator: EvaluatorConfig
    crop_scheduler: CropSchedulerConfig = CropSchedulerConfig()
    overrides: tuple = ()  # the --set items it was resolved with
    graph_file: str = ""

    def values(self) -> dict:
        """node name -> {parameter name: value}: every setting of every node."""
        return {f.name: to_values(getattr(self, f.name)) for f in fields(self) if f.name in NODE_CONFIGS}


def _first_copy(graph, name: str) -> str:
    """The graph's node `name`, or, on a robot of several arms, its first arm's copy (every copy has the same
    parameters: they differ in namespace only)."""
    names = [n.name for n in graph.nodes]
    if name in names:
        return name
    return next((n.name for n in graph.nodes if n.namespace and n.node_name == name), name)


def resolve(overrides: Iterable = (), graph_file: str | Path | None = None, run_dir=None) -> NodeConfigs:
    """The typed configurations of the closed loop's nodes from the graph file (default: the shipped
    spray_run.yaml) with the launcher's `--set` overrides ("key=value" strings or (key, value) pairs).
    LaunchError or ConfigError (both ValueErrors) naming what is wrong."""
    overrides = tuple(overrides)
    path = find_graph(str(graph_file) if graph_file else DEFAULT_GRAPH)
    graph = build_graph(load_graph_file(path), source=path, run_dir=run_dir, overrides=overrides)
    if graph.settings["mode"] != "lockstep":
        raise ConfigError(
            f"the closed loop runs the lockstep latency model; the graph's mode is "
            f"{graph.settings['mode']!r} (drop --set mode=...)"
        )
    configs = {}
    for name, cls in NODE_CONFIGS.items():
        if name in OPTIONAL_NODES and name in graph.disabled:
            configs[name] = cls()
            continue
        values = node_parameter_values(graph, _first_copy(graph, name))
        configs[name] = from_values(cls, values, where=f"node {name!r} of {path.name}", ignore=RCL_PARAMETERS)
    return NodeConfigs(
        **configs,
        overrides=tuple(o if isinstance(o, str) else f"{o[0]}={o[1]}" for o in overrides),
        graph_file=str(path),
    )
