"""One configuration, one wiring: every node the closed loop stands in for (simulator, moment extractor, scene
localizer, planner, velocity driver, evaluator), built in-process from its real class with the very ROS arguments
the launcher gives it (the shipped graph in lockstep, its generated params file), holds the same typed
configuration, value for value, as the closed loop builds from the graph (spray_eval.configuration.resolve) -
with the shipped values and with an override of the launcher's --set.

Run: scripts/run.sh python -m pytest tests/integration/test_configuration.py -q   (~20 s: the simulator renders
its textures when it is built)
"""

import pytest
import rclpy
from rclpy.context import Context

from spray_core.config import to_values
from spray_eval import configuration
from spray_launch.cli import DEFAULT_GRAPH, find_graph
from spray_launch.container import load_component
from spray_launch.graph import build_graph, component_ros_args, load_graph_file, resolve_programs, write_params_file

# The nodes that run alone in the shipped graph have no `component` there: their classes.
CLASSES = {
    "simulator": "spray_sim.sim_node:SimulatorNode",
    "scene_localizer": "spray_perception.scene_localizer_node:SceneLocalizerNode",
    "evaluator": "spray_eval.evaluator_node:EvaluatorNode",
    "crop_scheduler": "spray_planner.scheduler_node:CropSchedulerNode",
}
TWO_ARMS = "robot_geometry=robot_two_arms.yaml"


def node_configs(overrides, run_dir, domain) -> dict:
    """node name -> to_values of the config its real node built from the launcher's arguments (a node the graph
    leaves out, the crop scheduler of one arm, is not there; of a per-arm node, the first arm's copy)."""
    path = find_graph(DEFAULT_GRAPH)
    graph = build_graph(load_graph_file(path), source=path, run_dir=run_dir, overrides=overrides)
    assert graph.settings["mode"] == "lockstep"
    resolved = {r.spec.name: r for r in resolve_programs(graph)}
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    out = {}
    try:
        for name in configuration.NODE_CONFIGS:
            if name in graph.disabled:
                continue
            node_spec = resolved.get(name) or next(r for r in resolved.values() if r.spec.node_name == name)
            params = write_params_file(node_spec.spec, graph.use_sim_time, run_dir / "params")
            ros_args = component_ros_args(node_spec, params)  # the --ros-args part of its command line
            cls = load_component(node_spec.spec.component or CLASSES[name])
            node = cls(cli_args=ros_args, use_global_arguments=False, context=context)
            try:
                assert isinstance(node.config, configuration.NODE_CONFIGS[name]), name
                out[name] = to_values(node.config)
            finally:
                node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return out


@pytest.mark.parametrize(
    "overrides",
    [[], ["planner.servo_gain=12", "scene_localizer.segmentation.scale=1"], [TWO_ARMS]],
    ids=["shipped", "with --set", "two arms"],
)
def test_the_closed_loop_and_the_graph_run_with_the_same_values(overrides, ros_domain, tmp_path):
    loop = configuration.resolve(overrides, run_dir=tmp_path).values()
    nodes = node_configs(overrides, tmp_path, ros_domain)
    assert set(loop) == set(configuration.NODE_CONFIGS)
    # the crop scheduler runs with several arms only
    assert set(nodes) == set(loop) - (set() if TWO_ARMS in overrides else {"crop_scheduler"})
    for name in nodes:
        differ = {
            k: (nodes[name].get(k), loop[name].get(k))
            for k in nodes[name].keys() | loop[name].keys()
            if nodes[name].get(k) != loop[name].get(k) or type(nodes[name].get(k)) is not type(loop[name].get(k))
        }
        assert not differ, f"{name}: (node, closed loop) differ: {differ}"
    if TWO_ARMS in overrides:
        assert nodes["crop_scheduler"]["robot_geometry"] == nodes["planner"]["robot_geometry"] == "robot_two_arms.yaml"
    elif overrides:
        assert nodes["planner"]["servo_gain"] == 12.0 and nodes["scene_localizer"]["segmentation.scale"] == 1
    else:
        assert nodes["planner"]["servo_gain"] == 8.0 and nodes["scene_localizer"]["segmentation.scale"] == 2
