"""metadata.yaml of a rosbag2 bag directory (version 9, as rosbag2 Jazzy writes it), and its parsing for
versions 4..9. No rclpy here."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spray_bag import qos_yaml
from spray_bag.errors import BagError
from spray_core.config import load_yaml_file

METADATA_FILE = "metadata.yaml"
VERSION = 9


@dataclass
class TopicInfo:
    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list[dict] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


@dataclass
class FileInfo:
    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


@dataclass
class BagMetadata:
    storage_identifier: str = "mcap"
    relative_file_paths: list[str] = field(default_factory=list)
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    topics: list[TopicInfo] = field(default_factory=list)
    files: list[FileInfo] = field(default_factory=list)
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict | None = None
    ros_distro: str = "jazzy"
    version: int = VERSION

    def to_dict(self) -> dict:
        """The `rosbag2_bagfile_information` mapping, in rosbag2's key order."""
        return {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": int(self.duration_ns)},
            "starting_time": {"nanoseconds_since_epoch": int(self.starting_time_ns)},
            "message_count": int(self.message_count),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": [qos_yaml.normalize(p) for p in t.offered_qos_profiles],
                        "type_description_hash": t.type_description_hash,
                    },
                    "message_count": int(t.message_count),
                }
                for t in self.topics
            ],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": list(self.relative_file_paths),
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": int(f.starting_time_ns)},
                    "duration": {"nanoseconds": int(f.duration_ns)},
                    "message_count": int(f.message_count),
                }
                for f in self.files
            ],
            "custom_data": self.custom_data,
            "ros_distro": self.ros_distro,
        }

    def dump(self) -> str:
        """Text of metadata.yaml."""
        return yaml.safe_dump(
            {"rosbag2_bagfile_information": self.to_dict()}, sort_keys=False, default_flow_style=False
        )

    def serialized(self) -> str:
        """The YAML stored in the MCAP `rosbag2` metadata record under `serialized_metadata`."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def write(self, directory: Path) -> Path:
        path = Path(directory) / METADATA_FILE
        tmp = path.with_suffix(".yaml.tmp")
        tmp.write_text(self.dump(), encoding="utf-8")
        tmp.replace(path)
        return path


def _ns(node, key: str) -> int:
    if isinstance(node, dict):
        return int(node.get(key, 0))
    return int(node or 0)


def from_dict(info: dict) -> BagMetadata:
    """Parse a `rosbag2_bagfile_information` mapping (versions 4..9, ours and rosbag2's)."""
    try:
        topics = []
        for entry in info.get("topics_with_message_count") or []:
            tm = entry["topic_metadata"]
            topics.append(
                TopicInfo(
                    name=tm["name"],
                    type=tm["type"],
                    serialization_format=tm.get("serialization_format", "cdr"),
                    offered_qos_profiles=qos_yaml.parse_profiles(tm.get("offered_qos_profiles", "")),
                    type_description_hash=tm.get("type_description_hash", "") or "",
                    message_count=int(entry.get("message_count", 0)),
                )
            )
        files = [
            FileInfo(
                path=f["path"],
                starting_time_ns=_ns(f.get("starting_time"), "nanoseconds_since_epoch"),
                duration_ns=_ns(f.get("duration"), "nanoseconds"),
                message_count=int(f.get("message_count", 0)),
            )
            for f in info.get("files") or []
        ]
        return BagMetadata(
            version=int(info.get("version", 0)),
            storage_identifier=info.get("storage_identifier", ""),
            relative_file_paths=list(info.get("relative_file_paths") or [f.path for f in files]),
            starting_time_ns=_ns(info.get("starting_time"), "nanoseconds_since_epoch"),
            duration_ns=_ns(info.get("duration"), "nanoseconds"),
            message_count=int(info.get("message_count", 0)),
            topics=topics,
            files=files,
            compression_format=info.get("compression_format", "") or "",
            compression_mode=info.get("compression_mode", "") or "",
            custom_data=info.get("custom_data"),
            ros_distro=info.get("ros_distro", "") or "",
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"metadata does not have the rosbag2 layout: {type(exc).__name__}: {exc}") from exc


def read(directory: Path) -> BagMetadata:
    path = Path(directory) / METADATA_FILE
    doc = load_yaml_file(path, "bag metadata", BagError)
    if not isinstance(doc, dict) or "rosbag2_bagfile_information" not in doc:
        raise BagError(f"{path}: no 'rosbag2_bagfile_information' mapping")
    return from_dict(doc["rosbag2_bagfile_information"])
