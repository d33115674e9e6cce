#!/usr/bin/env python3
"""Point the ROS 2 wheels' rosidl CMake export files at this interpreter's include folders.

The PyPI ROS 2 wheels ship `<prefix>/share/<pkg>/cmake/export_<pkg>__rosidl_generator_pyExport.cmake`
files whose INTERFACE_INCLUDE_DIRECTORIES hard-code the Python and numpy include folders of the machine
that built the wheels (e.g. `/opt/python/cp311-cp311/include/python3.11`). A project interface package that
depends on those messages (std_msgs, geometry_msgs, ...) then fails to configure. This script rewrites those
entries to the running interpreter's `sysconfig.get_paths()['include']` and `numpy.get_include()`.

Idempotent and cheap: files that are already right are left untouched. Run it with the venv's Python after
every `pip install` (scripts/setup.sh does, on every setup):

    .venv/bin/python scripts/fix_rosidl_cmake_paths.py [--prefix .venv] [--check] [-v]
"""

from __future__ import annotations

import argparse
import re
import sys
import sysconfig
from pathlib import Path

_PROPERTY = re.compile(r'(INTERFACE_INCLUDE_DIRECTORIES\s+")([^"]*)(")')
_PYTHON_INCLUDE = re.compile(r"/include/python3\.\d+t?$")
_NUMPY_INCLUDE = re.compile(r"/numpy/(_core|core)/include$")


def wanted_paths() -> tuple[str, str]:
    import numpy

    return sysconfig.get_paths()["include"], numpy.get_include()


def rewrite_entry(entry: str, python_include: str, numpy_include: str) -> str:
    stripped = entry.rstrip("/")
    if _NUMPY_INCLUDE.search(stripped):
        return numpy_include
    if _PYTHON_INCLUDE.search(stripped):
        return python_include
    return entry


def rewrite_text(text: str, python_include: str, numpy_include: str) -> str:
    def fix(match: re.Match) -> str:
        entries = match.group(2).split(";")
        fixed = ";".join(rewrite_entry(e, python_include, numpy_include) if e else e for e in entries)
        return match.group(1) + fixed + match.group(3)

    return _PROPERTY.sub(fix, text)


def export_files(prefix: Path) -> list[Path]:
    return sorted(prefix.glob("share/*/cmake/export_*__rosidl_generator_pyExport.cmake"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix), help="install prefix (default: sys.prefix)")
    parser.add_argument("--check", action="store_true", help="only report files that need a rewrite (exit 1 if any)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)

    python_include, numpy_include = wanted_paths()
    for folder, header in ((python_include, "Python.h"), (numpy_include, "numpy")):
        if not Path(folder, header).exists():
            print(
                f"fix_rosidl_cmake_paths: warning: {folder} has no {header}; building interfaces will fail"
                " (install the Python development headers)",
                file=sys.stderr,
            )
    files = export_files(args.prefix)
    changed = []
    for path in files:
        text = path.read_text()
        new = rewrite_text(text, python_include, numpy_include)
        if new != text:
            changed.append(path)
            if not args.check:
                path.write_text(new)
        if args.verbose:
            print(f"{'rewrote' if new != text else 'ok     '} {path}")
    verb = "need a rewrite" if args.check else "rewritten"
    print(
        f"fix_rosidl_cmake_paths: {len(files)} rosidl export files under {args.prefix}/share,"
        f" {len(changed)} {verb} (python include {python_include}, numpy include {numpy_include})"
    )
    return 1 if (args.check and changed) else 0


if __name__ == "__main__":
    sys.exit(main())
