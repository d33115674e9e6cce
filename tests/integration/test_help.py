"""Every entry point answers --help and -h with a usage text on stdout and exit 0, without side effects: run in an
empty temporary working directory, with HOME and ROS_LOG_DIR pointing into other empty ones, nothing may appear in
any of them. rclpy.init writes its log file into ROS_LOG_DIR, so an entry point that started a node (a context, a
DDS participant, /rosout) leaves a file there; the control case below shows that this check catches one.

Entry points: every console_script of every src/*/setup.py (the installed programs), every scripts/*.py and the
`python -m` modules of spray_eval. The timeout is generous (a node that starts instead of answering would never
end); it is no timing assertion.

Run: scripts/run.sh python -m pytest tests/integration/test_help.py -q
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros2_ws" / "install"
MODULES = ("spray_run", "benchmark", "ablation", "bench_realtime", "faults", "paper_simulation")
TIMEOUT_S = 60.0


def console_scripts() -> list[tuple[str, str]]:
    """(package, script) of every console_scripts entry in src/*/setup.py."""
    out = []
    for setup in sorted(ROOT.glob("src/*/setup.py")):
        text = setup.read_text()
        for name in re.findall(r"[\"']\s*([A-Za-z0-9_\-]+)\s*=\s*[A-Za-z0-9_.]+:[A-Za-z0-9_]+\s*[\"']", text):
            out.append((setup.parent.name, name))
    return out


def entry_points() -> list[tuple[str, list[str]]]:
    cases = [(f"{pkg}/{name}", [str(INSTALL / pkg / "lib" / pkg / name)]) for pkg, name in console_scripts()]
    cases += [(f"scripts/{p.name}", [sys.executable, str(p)]) for p in sorted((ROOT / "scripts").glob("*.py"))]
    cases += [(f"-m spray_eval.{m}", [sys.executable, "-m", f"spray_eval.{m}"]) for m in MODULES]
    return cases


def run_isolated(argv, tmp_path):
    """argv in an empty cwd with HOME and ROS_LOG_DIR empty too; (process result, files that appeared)."""
    dirs = {k: tmp_path / k for k in ("cwd", "home", "ros_log")}
    for d in dirs.values():
        d.mkdir()
    env = dict(os.environ, HOME=str(dirs["home"]), ROS_LOG_DIR=str(dirs["ros_log"]), ROS_DOMAIN_ID="231")
    proc = subprocess.run(argv, cwd=dirs["cwd"], env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    created = sorted(str(p.relative_to(tmp_path)) for d in dirs.values() for p in d.rglob("*"))
    return proc, created


def test_every_kind_of_entry_point_is_found():
    names = [name for name, _ in entry_points()]
    for expected in ("spray_eval/spray_evaluator", "spray_sim/simulator", "spray_bag/record", "spray_launch/launch"):
        assert expected in names
    assert "scripts/launch.py" in names and "-m spray_eval.faults" in names
    assert len(names) == len(set(names))


@pytest.mark.parametrize("flag", ["--help", "-h"])
@pytest.mark.parametrize(("name", "argv"), entry_points(), ids=[name for name, _ in entry_points()])
def test_help_prints_usage_and_exits_0_without_side_effects(name, argv, flag, tmp_path):
    proc, created = run_isolated([*argv, flag], tmp_path)
    assert proc.returncode == 0, f"{name} {flag}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
    assert proc.stdout.lstrip().lower().startswith("usage:"), f"{name} {flag}: stdout {proc.stdout[:300]!r}"
    assert created == [], f"{name} {flag} created {created}"


def test_the_side_effect_check_sees_a_started_ros_context(tmp_path):
    code = "import rclpy; rclpy.init(); rclpy.shutdown(); print('usage: none')"
    proc, created = run_isolated([sys.executable, "-c", code], tmp_path)
    assert proc.returncode == 0 and any(c.startswith("ros_log") for c in created), created


def test_node_help_lists_the_typed_configuration():
    evaluator = INSTALL / "spray_eval" / "lib" / "spray_eval" / "spray_evaluator"
    proc = subprocess.run([str(evaluator), "--help"], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert "parameters (EvaluatorConfig" in proc.stdout
    assert "  spray_duration (float [s] in [0.05, 5.0], default 0.5): nozzle open time per leaf" in proc.stdout


def test_only_the_programs_own_arguments_ask_for_help():
    from spray_core.ros.node import help_requested

    assert help_requested(["prog", "-h"]) and help_requested(["prog", "--help", "--ros-args", "-p", "x:=1"])
    assert not help_requested(["prog", "--ros-args", "-p", "x:=1", "--help"]) and not help_requested(["prog"])
