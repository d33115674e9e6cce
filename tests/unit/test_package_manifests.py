"""Every package.xml declares what its Python code imports (a stock colcon/rosdep install resolves nothing else),
and every key it declares resolves on a stock Jazzy installation.

The imports are read with `ast` from each ament_python package's modules (exec_depend / depend) and from its
test/ folder (test_depend too); the standard library and the package itself are skipped; a third-party module
must map to its rosdep key below (a new dependency needs a line here and in package.xml, on purpose). A key is a
package of src/, a stock ROS package, a key of rosdistro's rosdep/python.yaml (ROSDISTRO_KEYS, looked up there),
or one the project defines in rosdep/spray.yaml (a rosdep source of its own, for what rosdistro lacks)."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src"
PROJECT_ROSDEP = ROOT / "rosdep" / "spray.yaml"
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "cv2": "python3-opencv",
    "pinocchio": "pinocchio",
    "matplotlib": "python3-matplotlib",
    "mcap": "python3-mcap-pip",  # rosdep/spray.yaml: PyPI's mcap
    "lz4": "python3-lz4",  # rosdep/spray.yaml: Debian's and Ubuntu's python3-lz4
    "zstandard": "python3-zstandard",  # rosdep/spray.yaml: python3-zstandard
    "foxglove": "python3-foxglove-sdk-pip",  # rosdep/spray.yaml: PyPI's foxglove-sdk
    "daqp": "python3-daqp-pip",  # rosdep/spray.yaml: PyPI's daqp (the MPC servo's QP solver)
    "serial": "python3-serial",  # pyserial (the driver's serial backend)
    "hypothesis": "python3-hypothesis",
    "pytest": "python3-pytest",
}
# keys of ros/rosdistro's rosdep/python.yaml (looked up there: python3-lz4, python3-zstandard and any python3-mcap
# or python3-foxglove key are not, hence rosdep/spray.yaml)
ROSDISTRO_KEYS = {
    "python3-numpy",
    "python3-yaml",
    "python3-opencv",
    "python3-matplotlib",
    "python3-serial",
    "python3-hypothesis",
    "python3-pytest",
}
ROS_PACKAGE_SUFFIXES = ("_msgs", "_interfaces")
# stock Jazzy packages (each a rosdep key of its own)
ROS_PACKAGES = {
    "rclpy",
    "ament_index_python",
    "rosidl_runtime_py",
    "rpyutils",
    "launch",
    "launch_ros",
    "ros2bag",
    "rosbag2_storage_mcap",
    "pinocchio",
    "ament_cmake",
    "rosidl_default_generators",
    "rosidl_default_runtime",
}
# what a package runs rather than imports: the stock bring-up records with `ros2 bag record -s mcap`
RUNS = {"spray_launch": {"ros2bag", "rosbag2_storage_mcap"}}
PYTHON_PACKAGES = sorted(p.parent.name for p in SRC.glob("*/setup.py"))
ALL_PACKAGES = sorted(p.parent.name for p in SRC.glob("*/package.xml"))


def imported_top_modules(package_dir: Path) -> dict[str, str]:
    """{top-level module: first file importing it} over the package's Python files (absolute imports only)."""
    found: dict[str, str] = {}
    for path in sorted(package_dir.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], str(path.relative_to(package_dir.parent)))
    return found


DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "buildtool_depend", "build_export_depend", "test_depend")


def declared_dependencies(package: str, tags=("exec_depend", "depend")) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text.strip() for tag in tags for e in root.iter(tag)}


def required_key(module: str) -> str | None:
    if module in sys.stdlib_module_names:
        return None
    if module in ROSDEP_KEYS:
        return ROSDEP_KEYS[module]
    if module in ROS_PACKAGES or module.startswith("spray_") or module.endswith(ROS_PACKAGE_SUFFIXES):
        return module
    raise AssertionError(f"no rosdep key known for the module {module!r}: add it to ROSDEP_KEYS")


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_package_xml_declares_every_import(package):
    declared = declared_dependencies(package)
    missing = {}
    for module, where in imported_top_modules(SRC / package / package).items():
        key = required_key(module)
        if key is not None and key != package and key not in declared:
            missing[key] = where
    assert not missing, f"{package}/package.xml lacks exec_depend for {missing}"
    assert RUNS.get(package, set()) <= declared, f"{package}/package.xml lacks {RUNS[package] - declared}"


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_package_xml_declares_every_test_import(package):
    test_dir = SRC / package / "test"
    if not test_dir.is_dir():
        pytest.skip(f"{package} has no test/")
    declared = declared_dependencies(package, ("exec_depend", "depend", "test_depend"))
    missing = {}
    for module, where in imported_top_modules(test_dir).items():
        key = required_key(module)
        if key is not None and key != package and key not in declared:
            missing[key] = where
    assert not missing, f"{package}/package.xml lacks test_depend for {missing}"


def project_rosdep() -> dict:
    return yaml.safe_load(PROJECT_ROSDEP.read_text())


def key_resolves(key: str, project_keys) -> bool:
    """Whether rosdep on a stock Jazzy installation (with rosdep/spray.yaml registered) knows the key."""
    is_ros = key in ROS_PACKAGES or key.endswith(ROS_PACKAGE_SUFFIXES)
    return key in ALL_PACKAGES or is_ros or key in ROSDISTRO_KEYS or key in project_keys


@pytest.mark.parametrize("package", ALL_PACKAGES)
def test_every_declared_key_resolves(package):
    keys = project_rosdep()
    unknown = sorted(k for k in declared_dependencies(package, DEPEND_TAGS) if not key_resolves(k, keys))
    assert not unknown, (
        f"{package}/package.xml: {unknown} are no rosdep keys (rosdistro's rosdep/python.yaml, a ROS package, a "
        f"package of src/), nor defined in {PROJECT_ROSDEP.relative_to(ROOT)}"
    )


def test_project_rosdep_file():
    # only keys rosdistro lacks, each for Debian and Ubuntu; a pip key installs what requirements.lock pins
    locked = {
        line.split("==")[0].strip().lower()
        for line in (ROOT / "requirements.lock").read_text().splitlines()
        if "==" in line and not line.lstrip().startswith("#")
    }
    used = set().union(*(declared_dependencies(p, DEPEND_TAGS) for p in ALL_PACKAGES))
    for key, rules in project_rosdep().items():
        assert key not in ROSDISTRO_KEYS and key in used, key
        assert set(rules) == {"debian", "ubuntu"}, key
        for rule in rules.values():
            if key.endswith("-pip"):
                assert set(rule["pip"]["packages"]) <= locked, (key, rule)
            else:
                assert isinstance(rule, list) and rule, (key, rule)


def test_the_key_check_sees_an_unknown_key():
    assert key_resolves("python3-serial", {}) and key_resolves("spray_core", {}) and key_resolves("nav_msgs", {})
    assert key_resolves("python3-mcap-pip", project_rosdep())
    assert not key_resolves("python3-mcap", project_rosdep()) and not key_resolves("python3-pyserial", {})


def test_the_check_sees_a_missing_dependency(tmp_path):
    # The check itself: a module importing an undeclared message package is reported.
    pkg = tmp_path / "demo" / "demo"
    pkg.mkdir(parents=True)
    (pkg / "node.py").write_text("import os\nfrom geometry_msgs.msg import Twist\nfrom .x import y\n")
    assert imported_top_modules(pkg) == {"os": "demo/node.py", "geometry_msgs": "demo/node.py"}
    assert required_key("os") is None and required_key("geometry_msgs") == "geometry_msgs"
    with pytest.raises(AssertionError, match="no rosdep key"):
        required_key("requests")
