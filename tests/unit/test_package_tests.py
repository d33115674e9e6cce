"""tests/package_tests.py, what `colcon test` runs per package: which unit tests are a package's, and that a
failing one fails the package's test."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "package_tests", Path(__file__).resolve().parents[1] / "package_tests.py"
)
pt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pt)


def test_a_test_belongs_to_the_packages_it_imports_and_spray_core_to_its_own(tmp_path):
    (tmp_path / "test_core.py").write_text("import numpy\nfrom spray_core.camera import x\n")
    (tmp_path / "test_planner.py").write_text("from spray_core import a\nimport spray_planner.ibvs\n")
    (tmp_path / "test_both.py").write_text("def f():\n    from spray_sim import s\n    import spray_planner\n")
    (tmp_path / "helper.py").write_text("import spray_core\n")  # no test file
    packages = {"spray_core", "spray_planner", "spray_sim"}

    def names(package):
        return [p.name for p in pt.unit_test_files(package, tmp_path, packages)]

    assert names("spray_core") == ["test_core.py"]
    assert names("spray_planner") == ["test_both.py", "test_planner.py"]
    assert names("spray_sim") == ["test_both.py"]


def test_every_python_package_has_its_colcon_test_and_unit_tests():
    for setup in sorted(pt.SRC.glob("*/setup.py")):
        package = setup.parent.name
        assert (setup.parent / "test" / "test_package.py").is_file(), package
        assert pt.unit_test_files(package), package
        assert package in pt.module_names(package) and len(pt.module_names(package)) > 1, package


def test_a_failing_unit_test_fails_the_package(tmp_path):
    bad = tmp_path / "test_bad.py"
    bad.write_text("def test_fails():\n    assert 1 == 2\n")
    with pytest.raises(AssertionError, match="exit 1"):
        pt.run_unit_tests("spray_core", [bad])
    good = tmp_path / "test_good.py"
    good.write_text("def test_passes():\n    assert True\n")
    pt.run_unit_tests("spray_core", [good])
