"""What `colcon test --packages-select <package>` runs for an ament_python package of src/ (its test/test_package.py
loads this file): every module of the package imports, and the project's unit tests of the package pass.

The unit tests of a package: the files of tests/unit that import it, apart from spray_core, whose tests are the
files that import no other package of the project (a test of the planner imports spray_core too: it is the
planner's). The closed-loop runs (`slow`) are left out, as in `make test-fast`. `make test` stays the project's
test command (lint, every unit and integration test); this is the per-package view a ROS workspace expects.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
UNIT = ROOT / "tests" / "unit"
CORE = "spray_core"
UNIT_TESTS_TIMEOUT_S = 1800


def project_packages() -> set[str]:
    return {p.parent.name for p in SRC.glob("*/package.xml")}


def imported_packages(path: Path, packages: set[str]) -> set[str]:
    """The project packages a Python file imports (absolute imports, anywhere in the file)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {n.split(".")[0] for n in names} & packages
    return found


def unit_test_files(package: str, unit_dir: Path = UNIT, packages: set[str] | None = None) -> list[Path]:
    """The unit test files of `package` (see the module's docstring)."""
    packages = project_packages() if packages is None else packages
    out = []
    for path in sorted(unit_dir.glob("test_*.py")):
        imported = imported_packages(path, packages)
        owners = imported - {CORE} or imported
        if package in owners:
            out.append(path)
    return out


def module_names(package: str) -> list[str]:
    """Every module of the package's Python package (src/<package>/<package>/**.py)."""
    base = SRC / package
    return sorted(
        ".".join(p.relative_to(base).with_suffix("").parts).removesuffix(".__init__")
        for p in (base / package).rglob("*.py")
    )


def import_all(package: str) -> None:
    """Import every module (a missing dependency or a syntax error names the module)."""
    failures = []
    for name in module_names(package):
        try:
            importlib.import_module(name)
        except Exception as exc:  # noqa: BLE001 - every failing module is listed, not only the first
            failures.append(f"{name}: {type(exc).__name__}: {exc}")
    assert not failures, "modules that do not import:\n" + "\n".join(failures)


def run_unit_tests(package: str, files: list | None = None) -> None:
    """The package's unit tests (or `files`) in a pytest of their own, from the project's root (its conftest, its
    settings), without colcon's PYTEST_ADDOPTS (its junit file is this run's)."""
    files = unit_test_files(package) if files is None else files
    assert files, f"no unit test of {package} in {UNIT}"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider"]
    done = subprocess.run([*cmd, *map(str, files)], cwd=ROOT, env=env, capture_output=True, text=True)
    tail = "\n".join(done.stdout.splitlines()[-40:])
    assert done.returncode == 0, f"{' '.join(cmd)} {len(files)} files: exit {done.returncode}\n{tail}\n{done.stderr}"
    print(tail.splitlines()[-1] if tail else "")


def package_tests(package: str):
    """The two tests of a package's test/test_package.py."""

    def test_modules_import():
        import_all(package)

    def test_unit_tests():
        run_unit_tests(package)

    if importlib.util.find_spec("pytest_timeout") is not None:  # the project's 300 s per test: a whole package's
        import pytest  # run takes up to ~3 min here, so give it more on a slower machine

        test_unit_tests = pytest.mark.timeout(UNIT_TESTS_TIMEOUT_S)(test_unit_tests)
    return test_modules_import, test_unit_tests
