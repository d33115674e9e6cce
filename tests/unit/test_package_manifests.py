"""Every package.xml declares what its Python code imports (a stock colcon/rosdep install resolves nothing else).

The imports are read with `ast` from each ament_python package's modules; the standard library and the package
itself are skipped; a third-party module must map to its rosdep key below (a new dependency needs a line here and
in package.xml, on purpose)."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "cv2": "python3-opencv",
    "pinocchio": "pinocchio",
    "matplotlib": "python3-matplotlib",
    "mcap": "python3-mcap",
    "lz4": "python3-lz4",
    "zstandard": "python3-zstandard",
    "foxglove": "python3-foxglove-sdk-pip",  # foxglove-sdk: PyPI only, rosdep's pip key
    "serial": "python3-serial",  # pyserial (spray_arm_driver serial backend)
}
ROS_PACKAGE_SUFFIXES = ("_msgs", "_interfaces")
ROS_PACKAGES = {"rclpy", "ament_index_python", "rosidl_runtime_py", "rpyutils"}
PYTHON_PACKAGES = sorted(p.parent.name for p in SRC.glob("*/setup.py"))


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


def declared_dependencies(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text.strip() for tag in ("exec_depend", "depend") for e in root.iter(tag)}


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


def test_the_check_sees_a_missing_dependency(tmp_path):
    # The check itself: a module importing an undeclared message package is reported.
    pkg = tmp_path / "demo" / "demo"
    pkg.mkdir(parents=True)
    (pkg / "node.py").write_text("import os\nfrom geometry_msgs.msg import Twist\nfrom .x import y\n")
    assert imported_top_modules(pkg) == {"os": "demo/node.py", "geometry_msgs": "demo/node.py"}
    assert required_key("os") is None and required_key("geometry_msgs") == "geometry_msgs"
    with pytest.raises(AssertionError, match="no rosdep key"):
        required_key("requests")
