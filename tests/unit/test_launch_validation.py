"""spray_launch.validation: every node's merged parameters against its typed configuration before the start, and
the launcher exiting 2 on a mistyped --set with the message and no node started.

Run: scripts/run.sh python -m pytest tests/unit/test_launch_validation.py -q
"""

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from spray_core.config import setting
from spray_launch.graph import LaunchError, build_graph, load_graph_file
from spray_launch.validation import CONFIG_CLASSES, check_values, config_reference, validate_parameters

ROOT = Path(__file__).resolve().parents[2]
SPRAY_RUN = ROOT / "src" / "spray_launch" / "config" / "spray_run.yaml"
LAUNCH = ROOT / "scripts" / "launch.py"


@dataclass(frozen=True)
class ToyConfig:
    rate: float = setting(30.0, "frame rate", unit="Hz", range=(1.0, 120.0))
    count: int = setting(3, "how many", range=(0, 10))
    encoding: str = setting("rgb8", "image encoding", choices=("rgb8", "bgr8"))
    low: float = setting(0.0, "lower bound", unit="m", range=(-1.0, 1.0))
    high: float = setting(0.5, "upper bound", unit="m", range=(-1.0, 1.0))

    def __post_init__(self):
        if self.low >= self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")


def test_valid_values_pass_and_rcl_parameters_are_no_settings():
    assert check_values(ToyConfig, {"rate": 30, "count": 0, "use_sim_time": True}, "node 'toy'") == []


def test_every_problem_is_named_with_the_node_the_key_and_what_it_takes():
    errors = check_values(
        ToyConfig, {"rate": "fast", "count": 11, "encoding": "yuv", "cuont": 2, "zzz_qqq": 1}, "node 'toy'"
    )
    assert len(errors) == 5
    text = "\n".join(errors)
    assert "node 'toy': rate = 'fast'" in text and "rate: float in [1.0, 120.0] Hz, default 30.0; frame rate" in text
    assert "count = 11 is outside its range [0, 10]" in text
    assert "encoding = 'yuv' is not one of ['rgb8', 'bgr8']" in text
    assert "unknown parameter 'cuont' (ToyConfig; did you mean 'count'?)" in text
    assert "unknown parameter 'zzz_qqq' (ToyConfig; it has rate, count, encoding, low, high)" in text


def test_an_int_for_a_bool_or_a_float_for_an_int_is_refused_as_rcl_would():
    assert "count = 2.0" in check_values(ToyConfig, {"count": 2.0}, "n")[0]
    assert check_values(ToyConfig, {"rate": True}, "n") != []


def test_the_class_own_rules_run_when_every_key_is_fine():
    errors = check_values(ToyConfig, {"low": 0.6, "high": 0.2}, "node 'toy'")
    assert len(errors) == 1 and "low (0.6) must be below high (0.2)" in errors[0]


def shipped(*overrides, raw=None):
    return build_graph(raw or load_graph_file(SPRAY_RUN), source=SPRAY_RUN, overrides=["domain_id=62", *overrides])


def test_the_shipped_graph_is_valid_and_every_parameterized_node_is_known():
    g = shipped()
    assert validate_parameters(g) == []
    for n in g.nodes:
        if n.pass_ros_args and n.name != "arm_guard":  # the guard takes program options, no parameters
            assert config_reference(n) in CONFIG_CLASSES.values(), n.name
    assert validate_parameters(shipped("compose=false", "mode=realtime", "method=baseline")) == []


def test_a_mistyped_override_fails_although_the_params_file_typed_the_parameter_first():
    with pytest.raises(LaunchError) as err:
        validate_parameters(shipped("simulator.parameters.num_leaves=four", "planner.servo_gian=3"))
    text = str(err.value)
    assert "nothing started" in text
    assert "node 'simulator' of spray_run.yaml: num_leaves = 'four'" in text and "int in [0, " in text
    assert "node 'planner' of spray_run.yaml: unknown parameter 'servo_gian'" in text and "'servo_gain'" in text


def test_a_params_file_and_ros_args_are_checked_too(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene_localizer:\n  ros__parameters:\n    segmentation: {scael: 2}\n")
    raw = load_graph_file(SPRAY_RUN)
    for n in raw["nodes"]:
        if n["name"] == "scene_localizer":
            n["params_files"] = [*n["params_files"], str(bad)]
        if n["name"] == "evaluator":
            n["ros_args"] = ["-p", "spray_duration:=9.0"]
    with pytest.raises(LaunchError) as err:
        validate_parameters(shipped(raw=raw))
    text = str(err.value)
    assert "node 'scene_localizer'" in text and "'segmentation.scael'" in text and "'segmentation.scale'" in text
    assert "node 'evaluator'" in text and "spray_duration = 9.0 is outside its range [0.05, 5.0]" in text


def test_a_node_unknown_to_the_launcher_is_a_warning_and_a_config_key_makes_it_checked():
    raw = {"nodes": [{"name": "later", "module": "some.new_node", "parameters": {"output_dir": "x", "gain": 2}}]}
    warnings = validate_parameters(build_graph(raw))
    assert len(warnings) == 1 and "node 'later': no typed configuration" in warnings[0]
    assert warnings[0].endswith("not checked before the start: gain, output_dir")
    raw["nodes"][0]["config"] = "spray_eval.config:EvaluatorConfig"
    with pytest.raises(LaunchError, match="node 'later' of graph: unknown parameter 'gain'"):
        validate_parameters(build_graph(raw))
    raw["nodes"][0]["parameters"] = {"output_dir": "x"}
    assert validate_parameters(build_graph(raw)) == []
    raw["nodes"][0]["config"] = "spray_eval.config:NoSuchConfig"
    with pytest.raises(LaunchError, match="'spray_eval.config:NoSuchConfig' cannot be loaded"):
        validate_parameters(build_graph(raw))
    raw["nodes"][0]["config"] = "not a class"
    with pytest.raises(LaunchError, match="config must be 'package.module:ClassName'"):
        build_graph(raw)


def test_launcher_exits_2_on_a_mistyped_set_with_the_message_and_starts_nothing(tmp_path):
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, str(LAUNCH), "--set", "simulator.parameters.num_leaves=four", "--set", f"log_dir={out}"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert "launch: error: invalid node parameters (nothing started)" in proc.stderr
    assert "node 'simulator' of spray_run.yaml: num_leaves = 'four'" in proc.stderr
    assert "[launch]" not in proc.stdout  # the supervisor never said a word: no node started
    assert list(tmp_path.iterdir()) == []  # no run directory either


def test_the_launcher_registry_gives_the_classes_the_closed_loop_resolves_with():
    from spray_eval.configuration import NODE_CONFIGS
    from spray_launch.validation import load_config_class

    one, two = shipped(), shipped("robot_geometry=robot_two_arms.yaml")  # the crop scheduler: several arms only
    for name, cls in NODE_CONFIGS.items():
        g = two if name in one.disabled else one
        assert load_config_class(config_reference(g.node(name))) is cls, name


def test_the_two_arm_graph_is_valid():
    assert validate_parameters(shipped("robot_geometry=robot_two_arms.yaml")) == []


def test_supervisor_prepare_refuses_bad_parameters_before_writing_anything(tmp_path):
    from spray_launch.supervisor import Supervisor

    g = build_graph(
        load_graph_file(SPRAY_RUN), source=SPRAY_RUN, run_dir=tmp_path, overrides=["planner.servo_gain=fast"]
    )
    with pytest.raises(LaunchError, match="node 'planner' of spray_run.yaml: servo_gain = 'fast'"):
        Supervisor(g, tmp_path).prepare()
    assert list(tmp_path.iterdir()) == []
