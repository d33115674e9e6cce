"""`colcon test --packages-select spray_launch`: every module of the package imports, and the project's
unit tests of it pass (tests/package_tests.py says which; `make test` is the project's whole test run)."""

import importlib.util
from pathlib import Path

import pytest

_HELPER = Path(__file__).resolve().parents[3] / "tests" / "package_tests.py"
if not _HELPER.is_file():
    pytest.skip(f"{_HELPER} not found: spray_launch outside the project's checkout", allow_module_level=True)
_spec = importlib.util.spec_from_file_location("spray_package_tests", _HELPER)
_helper = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_helper)

test_modules_import, test_unit_tests = _helper.package_tests("spray_launch")
