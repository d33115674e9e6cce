"""spray_launch.graph: parsing and validation of graph files, `--set` overrides, substitutions, program lookup in
colcon's layout, command lines and generated params files (no processes started).

Run: scripts/run.sh python -m pytest tests/unit/test_launch_graph.py -q
"""

import sys
from pathlib import Path

import pytest
import yaml

from spray_core.ros.params import load_yaml_parameters
from spray_launch.graph import (
    LaunchError,
    apply_overrides,
    build_graph,
    command_line,
    component_ros_args,
    container_document,
    find_executable,
    group_processes,
    load_graph_file,
    merged_env,
    node_parameter_values,
    params_document,
    parse_override,
    resolve_params_file,
    resolve_programs,
    write_params_file,
)

ROOT = Path(__file__).resolve().parents[2]
SPRAY_RUN = ROOT / "src" / "spray_launch" / "config" / "spray_run.yaml"


def graph(nodes, **settings):
    return {"settings": settings, "nodes": nodes}


def mod(name, **kw):
    return {"name": name, "module": "some.module", **kw}


# ------------------------------------------------------------------------------------ validation
def test_defaults_and_use_sim_time_follow_the_mode():
    g = build_graph(graph([mod("a")], domain_id=61))
    assert g.settings["mode"] == "lockstep" and g.use_sim_time is True
    assert g.settings["method"] == "potential_field" and g.settings["record"] is True
    assert g.settings["domain_id"] == 61
    g = build_graph(graph([mod("a")], mode="realtime", domain_id=61))
    assert g.use_sim_time is False
    a = g.node("a")
    assert a.required is True and a.exit_ends_run is False and a.enabled is True


def test_domain_id_defaults_to_the_environment(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "64")
    assert build_graph(graph([mod("a")])).settings["domain_id"] == 64
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert build_graph(graph([mod("a")])).settings["domain_id"] == 0


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"settings": {}, "nodes": [mod("a")], "extra": 1}, "unknown key(s) 'extra'"),
        (graph([mod("a")], modes="lockstep"), "settings: unknown key(s) 'modes'"),
        (graph([mod("a", paramters={"x": 1})]), "node 'a': unknown key(s) 'paramters'"),
        (graph([mod("a")], mode="fast"), "settings.mode must be one of ['lockstep', 'realtime']"),
        (graph([mod("a")], method="magic"), "settings.method must be one of"),
        (graph([mod("a")], domain_id=300), "domain_id must be an integer in 0..232"),
        (graph([mod("a")], record="yes"), "settings.record must be true or false"),
        (graph([mod("a")], shutdown_timeout=-1), "shutdown_timeout must be a number >= 0"),
        (
            graph([mod("a", shutdown_timeout="long")]),
            "node 'a': shutdown_timeout must be a number >= 0 (seconds) or null",
        ),
        (graph([]), "'nodes' must be a non-empty list"),
        (graph([mod("a"), mod("a")]), "two nodes are named 'a'"),
        (graph([{"name": "a"}]), "give exactly one of 'executable'"),
        (graph([{"name": "a", "module": "m", "program": "p.py"}]), "give exactly one of"),
        (graph([{"name": "a", "executable": "x"}]), "'executable' needs 'package'"),
        (graph([mod("bad-name")]), "'name' must be a ROS node name"),
        (graph([mod("a", required="no")]), "required must be true or false"),
        (graph([mod("a", parameters={"x": None})]), "parameter x has no value"),
        (graph([mod("a", parameters={"x": [1, "b"]})]), "a ROS array holds one type"),
        (graph([mod("a", remappings=["a:b"])]), "must be 'from:=to'"),
        (graph([mod("a", args=["${nope}"])]), "unknown substitution ${nope}"),
        (graph([mod("a", args=["x${record_options}"])]), "cannot be part of the string"),
        (graph([mod("a", enabled=False)]), "every node is disabled"),
    ],
)
def test_invalid_graphs_are_rejected_with_a_clear_message(raw, message):
    with pytest.raises(LaunchError) as exc:
        build_graph(raw, source="g.yaml")
    assert message in str(exc.value)
    assert "g.yaml" in str(exc.value)


def test_graph_file_errors(tmp_path):
    with pytest.raises(LaunchError, match="graph file not found"):
        load_graph_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("nodes: [\n")
    with pytest.raises(LaunchError, match="not valid YAML"):
        load_graph_file(bad)
    bad.write_text("- a\n- b\n")
    with pytest.raises(LaunchError, match="top level must be a mapping"):
        load_graph_file(bad)


# ------------------------------------------------------------------------------------- overrides
def test_parse_override_reads_yaml_values():
    assert parse_override("method=baseline") == ("method", "baseline")
    assert parse_override("record=false") == ("record", False)
    assert parse_override("sim.parameters.seed=3") == ("sim.parameters.seed", 3)
    assert parse_override("x.parameters.v=[1.5, 2]") == ("x.parameters.v", [1.5, 2])
    assert parse_override("log_dir=") == ("log_dir", "")
    for bad in ("method", "=3"):
        with pytest.raises(LaunchError, match="expected key=value"):
            parse_override(bad)


def test_overrides_of_settings_node_fields_and_parameters():
    raw = graph([mod("sim", parameters={"seed": 0, "cam": {"fx": 1.0}}), mod("planner", parameters=None)])
    data = apply_overrides(
        raw,
        [
            "method=baseline",
            "record=false",
            "record_options.args=[-a]",
            "sim.required=false",
            "sim.parameters.seed=3",
            "sim.parameters.cam.fx=2.5",
            "planner.parameters.gain=0.5",
        ],
    )
    assert raw["nodes"][0]["parameters"]["seed"] == 0  # the raw graph is not modified
    g = build_graph(data)
    assert g.settings["method"] == "baseline" and g.settings["record"] is False
    assert g.settings["record_options"] == {"args": ["-a"]}
    sim = g.node("sim")
    assert sim.required is False and sim.parameters == {"seed": 3, "cam": {"fx": 2.5}}
    assert g.node("planner").parameters == {"gain": 0.5}


def test_a_key_after_the_node_that_is_no_node_field_is_a_parameter():
    raw = graph([mod("sim", parameters={"seed": 0}), mod("planner")])
    g = build_graph(
        raw,
        overrides=[
            "planner.servo_gain=12",
            "sim.seed=3",
            "sim.segmentation.scale=2",
            "sim.required=false",
            "sim.parameters.num_leaves=4",
        ],
    )
    assert g.node("planner").parameters == {"servo_gain": 12}
    assert g.node("sim").parameters == {"seed": 3, "segmentation": {"scale": 2}, "num_leaves": 4}
    assert g.node("sim").required is False  # a node field stays a node field


@pytest.mark.parametrize(
    "override, message",
    [
        ("methd=baseline", "'methd' is neither a setting"),
        ("sim.args.x=1", "node field 'args' has no sub-keys"),
        ("sim.name=x", "'name' is not a node field"),
        ("sim=x", "'' is not a node field"),
        ("sim.required.x=1", "node field 'required' has no sub-keys"),
        ("mode.x=1", "setting 'mode' has no sub-keys"),
        ("mode=fast", "settings.mode must be one of"),
    ],
)
def test_bad_overrides_are_rejected(override, message):
    with pytest.raises(LaunchError, match=message.replace("(", r"\(").replace("[", r"\[")):
        build_graph(graph([mod("sim")]), overrides=[override])


# --------------------------------------------------------------------------------- substitutions
def test_substitutions_keep_types_and_expand_lists():
    nodes = [
        mod("sim", parameters={"mode": "${mode}", "tag": "run-${method}-${record}", "sim_time": "${use_sim_time}"}),
        mod(
            "rec",
            enabled="${record}",
            args=["-o", "${run_dir}/bag", "${record_options.args}"],
            outputs={"bag": "${run_dir}/bag"},
        ),
    ]
    g = build_graph(graph(nodes, record_options={"args": ["--all", "-x", 3]}), run_dir="/tmp/run1")
    sim = g.node("sim")
    assert sim.parameters == {"mode": "lockstep", "tag": "run-potential_field-true", "sim_time": True}
    rec = g.node("rec")
    assert rec.args == ["-o", "/tmp/run1/bag", "--all", "-x", "3"]
    assert rec.outputs == {"bag": "/tmp/run1/bag"}
    g = build_graph(graph(nodes, record_options={"args": []}), overrides=["record=false"])
    assert [n.name for n in g.nodes] == ["sim"] and g.disabled == ["rec"]


# ------------------------------------------------------------------------------ params files, argv
def test_generated_params_file_has_the_ros2_layout_and_is_read_back(tmp_path):
    g = build_graph(
        graph(
            [mod("planner", parameters={"method": "${method}", "gains": {"k": 2}, "v": [1.0, 2.0]})], method="baseline"
        )
    )
    spec = g.node("planner")
    doc = params_document(spec, g.use_sim_time)
    assert doc == {
        "planner": {"ros__parameters": {"method": "baseline", "gains": {"k": 2}, "v": [1.0, 2.0], "use_sim_time": True}}
    }
    path = write_params_file(spec, g.use_sim_time, tmp_path / "params")
    assert path == tmp_path / "params" / "planner.params.yaml"
    assert yaml.safe_load(path.read_text()) == doc
    # read back by the project's own loader, as rcl would: flattened dotted names
    assert load_yaml_parameters(path, "planner") == {
        "method": "baseline",
        "gains.k": 2,
        "v": [1.0, 2.0],
        "use_sim_time": True,
    }


def test_a_node_can_keep_its_own_use_sim_time():
    g = build_graph(graph([mod("sim", parameters={"use_sim_time": False})]))
    assert params_document(g.node("sim"), g.use_sim_time)["sim"]["ros__parameters"]["use_sim_time"] is False


@pytest.fixture(autouse=True)
def no_workspace(monkeypatch):
    """Program lookup sees only the fake install trees of the tests, not $SPRAY_ROOT/ros2_ws/install."""
    monkeypatch.delenv("SPRAY_ROOT", raising=False)


def fake_install(tmp_path, package, scripts=(), share=()):
    prefix = tmp_path / "install" / package
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).write_text("")
    for s in scripts:
        exe = prefix / "lib" / package / s
        exe.parent.mkdir(parents=True, exist_ok=True)
        exe.write_text("#!/bin/sh\n")
        exe.chmod(0o755)
    for rel, text in share:
        f = prefix / "share" / package / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return prefix


def test_find_executable_in_colcon_layout_and_clear_errors(tmp_path):
    prefix = fake_install(tmp_path, "spray_sim", scripts=["simulator"])
    settings = {"install_dir": str(tmp_path / "install")}
    assert find_executable("spray_sim", "simulator", settings, "") == prefix / "lib" / "spray_sim" / "simulator"
    # through AMENT_PREFIX_PATH alone
    assert find_executable("spray_sim", "simulator", {}, str(prefix)) == prefix / "lib" / "spray_sim" / "simulator"
    with pytest.raises(LaunchError) as exc:
        find_executable("spray_sim", "simulatr", settings, "")
    assert "'spray_sim' has no executable 'simulatr'" in str(exc.value) and "it has: simulator" in str(exc.value)
    with pytest.raises(LaunchError, match="package 'spray_planner' is not installed"):
        find_executable("spray_planner", "planner", settings, "")


def test_resolve_reports_every_missing_program_before_starting(tmp_path):
    fake_install(tmp_path, "spray_sim", scripts=["simulator"], share=[("config/sim.yaml", "simulator: {}\n")])
    raw = graph(
        [
            {
                "name": "simulator",
                "package": "spray_sim",
                "executable": "simulator",
                "params_files": ["pkg://spray_sim/config/sim.yaml"],
            },
            {"name": "planner", "package": "spray_planner", "executable": "planner"},
            {"name": "driver", "package": "spray_sim", "executable": "velocity_driver"},
            {"name": "extra", "program": "nope.py"},
        ],
        install_dir=str(tmp_path / "install"),
    )
    g = build_graph(raw, source=tmp_path / "g.yaml")
    with pytest.raises(LaunchError) as exc:
        resolve_programs(g, ament_prefix_path="")
    text = str(exc.value)
    assert "node 'planner': package 'spray_planner' is not installed" in text
    assert "node 'driver': package 'spray_sim' has no executable 'velocity_driver'" in text
    assert "node 'extra': program 'nope.py' not found" in text
    assert "simulator" not in text.replace("it has: simulator", "")


def test_command_line_order_names_and_remaps(tmp_path):
    prefix = fake_install(tmp_path, "spray_sim", scripts=["simulator"], share=[("config/sim.yaml", "simulator: {}\n")])
    (tmp_path / "local.yaml").write_text("simulator: {}\n")
    raw = graph(
        [
            {
                "name": "sim2",
                "package": "spray_sim",
                "executable": "simulator",
                "params_files": ["pkg://spray_sim/config/sim.yaml", "local.yaml"],
                "remappings": {"/joint_states": "/sim/joint_states"},
                "args": ["--verbose"],
                "ros_args": ["--log-level", "debug"],
            },
            {"name": "dummy", "module": "pkg.mod", "remappings": ["/a:=/b"]},
            {"name": "plain", "program": "local.yaml", "pass_ros_args": False, "args": ["x"]},
        ],
        install_dir=str(tmp_path / "install"),
    )
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=tmp_path / "run")
    sim, dummy, plain = resolve_programs(g, ament_prefix_path="")
    gen = tmp_path / "run" / "params" / "sim2.params.yaml"
    argv = command_line(sim, gen)
    assert argv == [
        str(prefix / "lib" / "spray_sim" / "simulator"),
        "--verbose",
        "--ros-args",
        "-r",
        "__node:=sim2",
        "--params-file",
        str(prefix / "share" / "spray_sim" / "config" / "sim.yaml"),
        "--params-file",
        str(tmp_path / "local.yaml"),
        "--params-file",
        str(gen),  # last: inline parameters win
        "-r",
        "/joint_states:=/sim/joint_states",
        "--log-level",
        "debug",
    ]
    assert command_line(dummy, None) == [
        sys.executable,
        "-m",
        "pkg.mod",
        "--ros-args",
        "-r",
        "__node:=dummy",
        "-r",
        "/a:=/b",
    ]
    assert command_line(plain, None) == [sys.executable, str(tmp_path / "local.yaml"), "x"]


def test_params_file_references(tmp_path):
    fake_install(tmp_path, "spray_sim", share=[("config/sim.yaml", "x: 1\n")])
    settings = {"install_dir": str(tmp_path / "install")}
    assert resolve_params_file("pkg://spray_sim/config/sim.yaml", settings, tmp_path, "").is_file()
    with pytest.raises(LaunchError, match="not found"):
        resolve_params_file("pkg://spray_sim/config/nope.yaml", settings, tmp_path, "")
    with pytest.raises(LaunchError, match="expected pkg://<package>/<path>"):
        resolve_params_file("pkg://spray_sim", settings, tmp_path, "")
    with pytest.raises(LaunchError, match="not found"):
        resolve_params_file("rel.yaml", settings, tmp_path, "")


def test_node_parameter_values_merge_files_inline_parameters_and_ros_args_as_rcl_does(tmp_path):
    fake_install(
        tmp_path,
        "pkg",
        share=[
            (
                "config/a.yaml",
                "/**:\n  ros__parameters: {shared: 1, rate: 5.0}\n"
                "planner:\n  ros__parameters: {rate: 10.0, gains: {kp: 1.0, ki: 0.1}, use_sim_time: false}\n"
                "other:\n  ros__parameters: {rate: 99.0}\n",
            ),
            ("config/b.yaml", "planner:\n  ros__parameters: {gains: {kp: 2.0}}\n"),
            ("config/c.yaml", "nobody:\n  ros__parameters: {rate: 1.0}\n"),
        ],
    )  # no entry for the planner: ignored
    late = tmp_path / "late.yaml"
    late.write_text("planner:\n  ros__parameters: {late: true}\n")
    raw = graph(
        [
            mod(
                "planner",
                params_files=["pkg://pkg/config/a.yaml", "pkg://pkg/config/b.yaml", "pkg://pkg/config/c.yaml"],
                parameters={"method": "${method}", "gains": {"ki": 0.2}},
                ros_args=["-p", "rate:=20.0", "--params-file", str(late), "-p", "other:rate:=7.0"],
            )
        ],
        install_dir=str(tmp_path / "install"),
    )
    g = build_graph(raw, overrides=["planner.gains.kd=0.5", "method=baseline"])
    values = node_parameter_values(g, "planner", ament_prefix_path="")
    assert values == {
        "shared": 1,
        "rate": 20.0,
        "gains.kp": 2.0,
        "gains.ki": 0.2,
        "gains.kd": 0.5,
        "method": "baseline",
        "use_sim_time": True,
        "late": True,
    }
    with pytest.raises(LaunchError, match="no \\(enabled\\) node 'driver'"):
        node_parameter_values(g, "driver")


def test_a_followed_parameter_starts_with_the_other_nodes_value(tmp_path):
    """`follow`: the parameter takes the value the followed node starts with (its files, inline parameters and
    --set overrides), as an inline parameter of its own; setting it too, naming no node or no parameter is an
    error before anything starts."""
    planner_file = tmp_path / "planner.yaml"
    planner_file.write_text("planner:\n  ros__parameters: {accel: 1.2, duration: 0.5, margin: 0.05}\n")
    nodes = [
        mod("planner", params_files=[str(planner_file)], parameters={"margin": 0.07}),
        mod(
            "scheduler",
            parameters={"own": 3},
            follow={"arm_accel": "planner.accel", "spray": "planner.duration", "margin": "planner.margin"},
        ),
    ]
    g = build_graph(graph(nodes), overrides=["planner.duration=0.8"])
    values = node_parameter_values(g, "scheduler")
    assert {k: values[k] for k in ("own", "arm_accel", "spray", "margin")} == {
        "own": 3,
        "arm_accel": 1.2,
        "spray": 0.8,
        "margin": 0.07,
    }
    with pytest.raises(LaunchError, match="parameter 'arm_accel' follows planner.accel .*set planner.accel instead"):
        build_graph(graph(nodes), overrides=["scheduler.arm_accel=2.0"])
    for follow, message in (
        ({"x": "driver.accel"}, "follow names 'driver', which is no node"),
        ({"x": "planner.no_such"}, "node 'planner' has no parameter 'no_such'"),
        ({"x": "planner"}, "is not <node>.<parameter>"),
    ):
        with pytest.raises(LaunchError, match=message):
            build_graph(graph([nodes[0], mod("scheduler", follow=follow)]))


def test_the_crop_scheduler_reckons_with_the_planners_values():
    """The shipped graph: what the crop scheduler reckons of the arms' moves is the planner's, --set included."""
    from spray_eval import configuration

    configs = configuration.resolve(
        ["robot_geometry=robot_two_arms.yaml", "planner.rendezvous_accel=1.5", "planner.spray_duration=0.6"]
    )
    schedule, task = configs.crop_scheduler.schedule, configs.planner.task
    assert (schedule.arm_accel, schedule.spray_duration) == (1.5, 0.6)
    assert (schedule.min_window_time, schedule.arm_speed) == (task.min_window_time, task.preposition_speed)
    assert (configs.crop_scheduler.joint_margin, configs.crop_scheduler.default_diameter) == (
        task.joint_margin,
        task.default_diameter,
    )
    with pytest.raises(LaunchError, match="set planner.rendezvous_accel instead"):
        configuration.resolve(["robot_geometry=robot_two_arms.yaml", "crop_scheduler.arm_accel=1.5"])


# ----------------------------------------------------------------------------------- shipped graph
def test_shipped_spray_run_graph_is_valid_and_complete():
    raw = load_graph_file(SPRAY_RUN)
    g = build_graph(raw, source=SPRAY_RUN, run_dir="/tmp/r", overrides=["domain_id=62"])
    by_name = {n.name: n for n in g.nodes}
    expected = {
        "simulator": ("spray_sim", "simulator"),
        "moment_extractor": ("spray_perception", "moment_extractor"),
        "scene_localizer": ("spray_perception", "scene_localizer"),
        "planner": ("spray_planner", "planner"),
        "velocity_driver": ("spray_arm_driver", "velocity_driver"),
        "recorder": ("spray_bag", "record"),
        "evaluator": ("spray_eval", "spray_evaluator"),
        "arm_guard": ("spray_arm_driver", "arm_guard"),
        "state_publisher": ("spray_description", "state_publisher"),
    }
    assert {k: (v.package, v.executable) for k, v in by_name.items()} == expected
    assert g.settings["arm_guard"] == "arm_guard" and not by_name["arm_guard"].required
    assert by_name["arm_guard"].args[:2] == ["--duration", "1.0"]  # ${stop_arm_duration}
    # the world, the control chain and the arm stop first; the scene localizer after them; the rest normal
    assert {n.name: n.priority for n in g.nodes if n.priority} == {
        "arm_guard": {"nice": -10},
        "simulator": {"nice": -10},
        "velocity_driver": {"nice": -10},
        "scene_localizer": {"nice": -5},
    }
    assert g.settings["record"] is True and g.settings["mode"] == "lockstep"
    assert by_name["simulator"].exit_ends_run and by_name["simulator"].parameters["mode"] == "lockstep"
    assert by_name["planner"].parameters["method"] == "potential_field"
    assert by_name["recorder"].outputs == {"bag": "/tmp/r/bag"}
    assert by_name["recorder"].shutdown_timeout == 30.0 and by_name["planner"].shutdown_timeout is None
    g = build_graph(raw, source=SPRAY_RUN, overrides=["method=baseline", "mode=realtime", "record=false"])
    assert g.node("planner").parameters["method"] == "baseline"
    assert g.node("simulator").parameters["mode"] == "realtime" and not g.use_sim_time
    assert "recorder" in g.disabled


# ------------------------------------------------------------------------------------- containers
def comp(name, container="control", **kw):
    return mod(name, component=f"pkg.{name}_node:{name.title()}Node", container=container, **kw)


@pytest.mark.parametrize(
    "node, message",
    [
        (mod("a", container="control"), "container 'control' needs the node's 'component'"),
        (mod("a", component="no_colon"), "component must be 'package.module:ClassName'"),
        (comp("a", container="bad-name"), "container must be a name"),
        (comp("a", args=["--x"]), "a node in a container cannot set args"),
        (comp("a", exit_ends_run=True), "a node in a container cannot set exit_ends_run"),
        (comp("a", pass_ros_args=False), "a node in a container cannot set pass_ros_args: false"),
        (comp("a", container="a"), "its container 'a' has the name of a node"),
    ],
)
def test_invalid_containers_are_rejected(node, message):
    with pytest.raises(LaunchError) as exc:
        build_graph(graph([node, mod("other")]), source="g.yaml")
    assert message in str(exc.value)


def test_nodes_of_a_container_make_one_process_with_their_own_ros_arguments(tmp_path):
    raw = graph(
        [
            comp("extractor"),
            mod("sim"),
            comp("planner", remappings={"/a": "/b"}, required=False),
            comp("other", container="second"),
        ],
        install_dir=str(tmp_path / "install"),
    )
    g = build_graph(raw, source=tmp_path / "g.yaml", run_dir=tmp_path / "run")
    resolved = resolve_programs(g, ament_prefix_path="")
    procs = group_processes(resolved)
    assert [(p.name, p.container, [m.spec.name for m in p.members]) for p in procs] == [
        ("control", True, ["extractor", "planner"]),
        ("sim", False, ["sim"]),
        ("second", True, ["other"]),
    ]
    pfiles = {n.spec.name: tmp_path / f"{n.spec.name}.params.yaml" for n in resolved}
    doc = container_document(procs[0], pfiles)
    assert doc["container"] == "control"
    assert [c["component"] for c in doc["components"]] == [
        "pkg.extractor_node:ExtractorNode",
        "pkg.planner_node:PlannerNode",
    ]
    # the very ROS arguments of the node's own command line: name, params files, remappings
    planner = resolved[2]
    alone = command_line(planner, pfiles["planner"])
    assert (
        doc["components"][1]["ros_args"]
        == alone[alone.index("--ros-args") :]
        == component_ros_args(planner, pfiles["planner"])
    )
    assert doc["components"][1]["ros_args"] == [
        "--ros-args",
        "-r",
        "__node:=planner",
        "--params-file",
        str(pfiles["planner"]),
        "-r",
        "/a:=/b",
    ]


def test_compose_false_runs_every_node_alone():
    g = build_graph(graph([comp("extractor"), comp("planner")]), overrides=["compose=false"])
    assert [n.container for n in g.nodes] == [None, None]
    assert [n.component for n in g.nodes] == ["pkg.extractor_node:ExtractorNode", "pkg.planner_node:PlannerNode"]
    assert [p.container for p in group_processes(resolve_programs(g, ament_prefix_path=""))] == [False, False]


def test_members_environments_merge_and_conflicts_are_errors():
    g = build_graph(graph([comp("a", env={"X": "1", "Y": "2"}), comp("b", env={"X": "1", "Z": "3"})]))
    (proc,) = group_processes(resolve_programs(g, ament_prefix_path=""))
    assert merged_env(proc) == {"X": "1", "Y": "2", "Z": "3"}
    g = build_graph(graph([comp("a", env={"X": "1"}), comp("b", env={"X": "2"})]))
    (proc,) = group_processes(resolve_programs(g, ament_prefix_path=""))
    with pytest.raises(LaunchError, match="nodes 'a' and 'b' set X differently"):
        merged_env(proc)


def test_shipped_graph_composes_the_control_chain_with_classes_that_exist():
    import importlib

    raw = load_graph_file(SPRAY_RUN)
    g = build_graph(raw, source=SPRAY_RUN, overrides=["domain_id=62"])
    assert g.settings["compose"] is True
    composed = {n.name: n.component for n in g.nodes if n.container == "control"}
    assert set(composed) == {"moment_extractor", "planner", "velocity_driver"}
    for ref in composed.values():
        module, _, cls = ref.partition(":")
        assert isinstance(getattr(importlib.import_module(module), cls), type), ref
    g = build_graph(raw, source=SPRAY_RUN, overrides=["compose=false"])
    assert all(n.container is None for n in g.nodes)


# --------------------------------------------------------------------------------------- priority
@pytest.mark.parametrize(
    "priority, message",
    [
        ({"nice": -21}, "priority.nice must be an integer in -20..19"),
        ({"nice": "high"}, "priority.nice must be an integer in -20..19"),
        ({"policy": "deadline", "priority": 5}, "priority.policy must be one of ['fifo', 'rr']"),
        ({"policy": "fifo", "priority": 0}, "priority.priority (real time) must be an integer in 1..99"),
        ({"policy": "fifo"}, "priority must be {nice: N} or {policy: fifo|rr, priority: P}"),
        ({"nice": 1, "policy": "fifo"}, "priority must be {nice: N}"),
        (10, "priority must be {nice: N}"),
    ],
)
def test_invalid_priorities_are_rejected(priority, message):
    with pytest.raises(LaunchError) as exc:
        build_graph({"nodes": [mod("a", priority=priority)]})
    assert message in str(exc.value) and "node 'a'" in str(exc.value)


def test_priorities_of_nodes_and_containers(tmp_path):
    from spray_launch.supervisor import Supervisor

    nodes = [
        mod("sim", priority={"nice": -5}),
        mod("p", component="m:P", container="c", priority={"nice": -10}),
        mod("d", component="m:D", container="c", priority={"policy": "fifo", "priority": 10}),
        mod("e", component="m:E", container="c"),
        mod("other"),
    ]
    g = build_graph(
        {"settings": {"log_dir": str(tmp_path)}, "nodes": nodes},
        run_dir=tmp_path / "run",
        overrides=["other.priority.nice=3"],
    )
    assert g.node("sim").priority == {"nice": -5} and g.node("other").priority == {"nice": 3}
    by_name = {c.name: c for c in Supervisor(g, tmp_path / "run").prepare()}
    assert by_name["c"].node.spec.priority == {"policy": "fifo", "priority": 10}  # the highest of its members'
    assert by_name["sim"].node.spec.priority == {"nice": -5}


def test_a_node_named_like_a_setting_takes_its_sub_key_overrides():
    raw = load_graph_file(SPRAY_RUN)
    g = build_graph(raw, source=SPRAY_RUN, overrides=["arm_guard.enabled=false", "arm_guard=arm_guard"])
    assert "arm_guard" in g.disabled and g.settings["arm_guard"] == "arm_guard"


def test_the_arm_backend_reaches_the_driver_and_ros2_control_refuses_the_simulator():
    raw = load_graph_file(SPRAY_RUN)
    for backend in ("sim", "serial"):
        g = build_graph(raw, source=SPRAY_RUN, overrides=[f"arm_backend={backend}"])
        driver = next(n for n in g.nodes if n.name == "velocity_driver")
        assert driver.parameters["backend"] == backend
        assert ("serial_device" in {n.name for n in g.nodes}) == (backend == "serial")  # the device in the loop
    with pytest.raises(LaunchError, match=r"arm_backend ros2_control .* not the simulator .*simulator.enabled=false"):
        build_graph(raw, source=SPRAY_RUN, overrides=["arm_backend=ros2_control"])
    with pytest.raises(
        LaunchError, match=r"backend 'serial' but settings.arm_backend is 'sim'.*--set arm_backend=serial"
    ):
        build_graph(raw, source=SPRAY_RUN, overrides=["velocity_driver.backend=serial"])
    g = build_graph(raw, source=SPRAY_RUN, overrides=["arm_backend=ros2_control", "simulator.enabled=false"])
    assert next(n for n in g.nodes if n.name == "velocity_driver").parameters["backend"] == "ros2_control"


def test_the_arm_guard_stops_the_ros2_control_controller_the_driver_commands():
    g = build_graph(load_graph_file(SPRAY_RUN), source=SPRAY_RUN)
    guard = next(n for n in g.nodes if n.name == g.settings["arm_guard"])
    args = list(guard.args)
    topic = args[args.index("--ros2-control-topic") + 1]
    joints = args[args.index("--ros2-control-joints") + 1].split(",")
    driver_yaml = ROOT / "src" / "spray_arm_driver" / "config" / "driver.yaml"
    r2c = yaml.safe_load(driver_yaml.read_text())["velocity_driver"]["ros__parameters"]["ros2_control"]
    assert (topic, joints) == (r2c["command_topic"], list(r2c["joints"]))
