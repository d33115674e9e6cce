"""A container: several nodes of the graph in one process and one executor (rclpy has no component container).

    python -m spray_launch.container <run_dir>/params/<container>.container.yaml

The spec file is written by the launcher (graph.container_document):

    container: control
    executor: events                # or single_threaded (settings.container_executor)
    components:
      - name: planner
        component: spray_planner.planner_node:PlannerNode
        ros_args: [--ros-args, -r, "__node:=planner", --params-file, ..., -r, "/a:=/b"]

Each component is the node's class, built as `Class(cli_args=ros_args, use_global_arguments=False)`: the same
name, parameters and remappings it gets as a process of its own. Why compose: the moment extractor, planner and
driver pass each frame's answer along a chain; in one process a hand-off needs no process switch (Fast DDS
delivers inside the participant), which on two busy cores is most of each hop's latency (docs/RESULTS.md §4).

The nodes are spun by spray_core.ros.node.spin_nodes: SIGINT/SIGTERM end the spin, then every node's
`on_shutdown` runs in order (the planner closes the nozzle, the driver sends a zero command). A bad spec file or a
component that cannot be imported or built exits with code 2 and says which.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import sys
from pathlib import Path

from spray_core.config import load_yaml_file
from spray_core.ros.node import EXECUTORS, spin_nodes


class ContainerError(ValueError):
    """The spec file or one of its components is unusable; the message says which."""


def load_spec(path) -> dict:
    """The checked spec mapping: `container` (str) and `components` [{name, component, ros_args}]."""
    path = Path(path)
    spec = load_yaml_file(path, "the container spec", ContainerError)
    if not isinstance(spec, dict) or not isinstance(spec.get("container"), str):
        raise ContainerError(f"{path}: expected a mapping with 'container' (a name) and 'components'")
    comps = spec.get("components")
    if spec.setdefault("executor", "single_threaded") not in EXECUTORS:
        raise ContainerError(f"{path}: executor must be one of {', '.join(EXECUTORS)}, got {spec['executor']!r}")
    if not isinstance(comps, list) or not comps:
        raise ContainerError(f"{path}: 'components' must be a non-empty list")
    for i, c in enumerate(comps):
        ok = (
            isinstance(c, dict)
            and isinstance(c.get("name"), str)
            and isinstance(c.get("component"), str)
            and isinstance(c.get("ros_args"), list)
            and all(isinstance(a, str) for a in c["ros_args"])
        )
        if not ok:
            raise ContainerError(
                f"{path}: components[{i}] needs 'name', 'component' (module:Class) and "
                f"'ros_args' (a list of strings), got {c!r}"
            )
    return spec


def load_component(ref: str):
    """The class named by "package.module:ClassName"."""
    module_name, sep, cls_name = ref.partition(":")
    if not sep or not module_name or not cls_name:
        raise ContainerError(f"component {ref!r}: expected 'package.module:ClassName'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ContainerError(f"component {ref!r}: cannot import {module_name}: {exc}") from exc
    cls = getattr(module, cls_name, None)
    if not isinstance(cls, type):
        raise ContainerError(f"component {ref!r}: {module_name} has no class {cls_name}")
    return cls


def node_factories(spec: dict) -> list:
    """One factory per component (classes imported now, nodes built by spin_nodes once rclpy is initialised)."""
    return [
        functools.partial(load_component(c["component"]), cli_args=list(c["ros_args"]), use_global_arguments=False)
        for c in spec["components"]
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="container", description=__doc__.splitlines()[0])
    ap.add_argument("spec", help="the container spec file written by the launcher")
    args = ap.parse_args(argv)
    try:
        spec = load_spec(args.spec)
        factories = node_factories(spec)
    except ContainerError as exc:
        print(f"container: error: {exc}", file=sys.stderr)
        return 2
    names = ", ".join(c["name"] for c in spec["components"])
    print(f"container {spec['container']} ({spec['executor']} executor): {names}", flush=True)
    profile = os.environ.get("SPRAY_PROFILE")  # a file: the container's cProfile statistics, written at its end
    profiler = None
    if profile:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        # no global ROS arguments: each node has its own
        code = spin_nodes(factories, args=[sys.argv[0]], executor_kind=spec["executor"])
    except Exception as exc:  # noqa: BLE001 - a node that cannot be built: say which, exit 2
        print(f"container {spec['container']}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile)
    return code


if __name__ == "__main__":
    sys.exit(main())
