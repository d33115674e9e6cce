"""The shipped parameter files are the one source of values: each node's YAML lists exactly the settings its
typed configuration declares (nothing missing, nothing unknown), and every value passes the same checks the
node applies (type, range, choices)."""

import pytest

from spray_core.config import describe, from_values
from spray_eval.configuration import NODE_CONFIGS, RCL_PARAMETERS
from spray_launch.cli import DEFAULT_GRAPH, find_graph
from spray_launch.graph import build_graph, load_graph_file, resolve_params_file


def shipped_node(node_name: str):
    """(its params files, the parameters the graph has follow another node's) of the shipped graph's node."""
    path = find_graph(DEFAULT_GRAPH)
    graph = build_graph(load_graph_file(path), source=path)
    if node_name in graph.disabled:  # a node of several arms only (the crop scheduler)
        graph = build_graph(load_graph_file(path), source=path, overrides=["robot_geometry=robot_two_arms.yaml"])
    spec = graph.node(node_name)
    return [resolve_params_file(f, graph.settings, path.parent) for f in spec.params_files], set(spec.follow)


@pytest.mark.parametrize("node_name", list(NODE_CONFIGS))
def test_each_node_yaml_lists_exactly_its_settings_with_valid_values(node_name):
    from spray_core.config import params_file_values

    cls = NODE_CONFIGS[node_name]
    files, followed = shipped_node(node_name)
    assert len(files) == 1, files  # one shipped file per node: the one source of its values
    values = params_file_values(files[0], node_name)
    # a parameter the graph has follow another node's (`follow`: the crop scheduler's share of the planner's) is
    # that node's to give, never its own file's
    assert not followed & set(values), f"{files[0]} repeats {sorted(followed & set(values))}, which follow another node"
    declared = {s.name for s in describe(cls)} - followed
    given = set(values) - set(RCL_PARAMETERS)
    assert not declared - given, f"{files[0]} lacks {sorted(declared - given)} of {node_name}"
    assert not given - declared, f"{files[0]} has unknown {sorted(given - declared)} for {node_name}"
    from_values(cls, values, where=str(files[0]), ignore=RCL_PARAMETERS)  # raises ConfigError naming the key


def test_every_setting_has_a_one_line_description():
    for cls in NODE_CONFIGS.values():
        for s in describe(cls):
            assert s.description and "\n" not in s.description and len(s.text) < 200, (cls.__name__, s.name)
