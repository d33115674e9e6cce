"""Full message definitions as rosbag2_storage_mcap builds them (schema encoding `ros2msg`).

The text of `<pkg>/msg/<Type>.msg` (found in `<prefix>/share/<pkg>/msg/` of every AMENT_PREFIX_PATH entry), then
for every dependency not yet seen, depth first, in sorted order: a newline, a line of 80 `=`, `MSG: pkg/Type`
and that dependency's text (rosbag2_storage_mcap/src/message_definition_cache.cpp). No rclpy here.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from spray_bag.errors import UnknownTypeError

SEPARATOR = "=" * 80
PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)
# Same patterns as message_definition_cache.cpp.
_TYPENAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
MAX_DEPTH = 50


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'sensor_msgs/msg/Image' or 'sensor_msgs/Image' -> ('sensor_msgs', 'msg', 'Image')."""
    match = _TYPENAME.match(type_name)
    if not match:
        raise UnknownTypeError(f"message type name '{type_name}' is not of the form pkg/msg/Type")
    return match.group(1), (match.group(2) or "msg/").rstrip("/"), match.group(3)


def parse_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text as 'pkg/Type', sorted (std::set order)."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        deps.add(name if "/" in name else f"{package}/{name}")
    return sorted(deps)


class DefinitionCache:
    """Loads .msg files from the ament prefixes and concatenates full definitions; caches both."""

    def __init__(self, ament_prefix_path: str | None = None):
        if ament_prefix_path is None:
            ament_prefix_path = os.environ.get("AMENT_PREFIX_PATH", "")
        self.prefixes = [Path(p) for p in ament_prefix_path.split(os.pathsep) if p]
        self._texts: dict[str, str] = {}
        self._full: dict[str, str] = {}
        self._hashes: dict[str, str] = {}

    def msg_file(self, type_name: str) -> Path:
        package, namespace, name = split_type_name(type_name)
        for prefix in self.prefixes:
            path = prefix / "share" / package / namespace / f"{name}.msg"
            if path.is_file():
                return path
        raise UnknownTypeError(
            f"no definition for '{type_name}': {package}/{namespace}/{name}.msg not found under the share/ "
            f"folder of any AMENT_PREFIX_PATH entry ({len(self.prefixes)} prefixes)"
        )

    def type_hash(self, type_name: str) -> str:
        """The installed type's RIHS01 hash ('RIHS01_<64 hex>', what rosbag2 Jazzy records as the topic's type
        hash): from the type description rosidl installs beside the .msg (`<Type>.json`, `type_hashes`, the
        entry of the type itself); '' when the package has none (built before Iron). UnknownTypeError when the
        type is not installed at all."""
        key = "/".join(split_type_name(type_name))
        if key not in self._hashes:
            path = self.msg_file(type_name).with_suffix(".json")
            self._hashes[key] = _hash_from_description(path, key) if path.is_file() else ""
        return self._hashes[key]

    def text(self, type_name: str) -> str:
        key = "/".join(split_type_name(type_name)[::2])
        if key not in self._texts:
            self._texts[key] = self.msg_file(type_name).read_text(encoding="utf-8")
        return self._texts[key]

    def full_text(self, type_name: str) -> str:
        """The concatenated definition of `type_name` ('pkg/msg/Type'), as rosbag2 stores it in the schema."""
        if type_name in self._full:
            return self._full[type_name]
        seen: set[str] = set()

        def append(name: str, depth: int) -> str:
            if depth <= 0:
                raise UnknownTypeError(f"maximum recursion depth resolving the definition of {type_name}")
            text = self.text(name)
            result = text
            for dep in parse_dependencies(text, split_type_name(name)[0]):
                if dep not in seen:
                    seen.add(dep)
                    result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
            return result

        self._full[type_name] = append(type_name, MAX_DEPTH)
        return self._full[type_name]


def _hash_from_description(path: Path, type_name: str) -> str:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        for entry in doc["type_hashes"]:
            if entry["type_name"] == type_name:
                return str(entry["hash_string"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UnknownTypeError(f"type description {path} unreadable: {type(exc).__name__}: {exc}") from exc
    raise UnknownTypeError(f"type description {path} has no hash of {type_name}")


def split_full_text(full_text: str) -> dict[str, str]:
    """Inverse of full_text: {'' : root text, 'pkg/Type': text, ...} (for checks and tools)."""
    parts = full_text.split(f"\n{SEPARATOR}\n")
    out = {"": parts[0]}
    for part in parts[1:]:
        header, _, body = part.partition("\n")
        if not header.startswith("MSG: "):
            raise ValueError(f"definition section without 'MSG: pkg/Type' line: {header[:60]!r}")
        out[header[5:].strip()] = body
    return out
