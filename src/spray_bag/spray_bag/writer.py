"""Writes a rosbag2 bag directory with MCAP storage, indistinguishable for readers from rosbag2_storage_mcap's
output: profile `ros2`; one schema per type (`ros2msg`, full concatenated definition); channels with message
encoding `cdr` and metadata `offered_qos_profiles` + `topic_type_hash`; a `rosbag2` metadata record holding
`serialized_metadata` and `ROS_DISTRO`; statistics, message indexes, chunk compression; metadata.yaml (v9)
beside `<bag>_0.mcap`, `<bag>_1.mcap`, ... when split by size or duration. No rclpy here.

Every chunk goes to the operating system as soon as it is complete (unbuffered file), so after a SIGKILL
everything up to the last complete chunk is on disk and readable (see reader.recover); `flush()` closes the chunk
in progress early (the recorder does at least twice a second, so a crash loses at most that much).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from spray_bag import qos_yaml
from spray_bag.definitions import DefinitionCache
from spray_bag.errors import BagError
from spray_bag.metadata import BagMetadata, FileInfo, TopicInfo

LIBRARY = "spray_bag"
DEFAULT_CHUNK_SIZE = 768 * 1024  # mcap::McapWriterOptions default
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _DirectStream:
    """Unbuffered output with tell(): each record write reaches the OS at once (kill -9 safe up to it)."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self):
        pass

    def close(self):
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Topic:
    info: TopicInfo
    definition: str
    file_count: int = 0


class BagWriter:
    """bag = BagWriter('out/run1'); bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', offers, hash);
    bag.write('/joint_states', cdr_bytes, log_time_ns, publish_time_ns); bag.close()."""

    def __init__(
        self,
        directory,
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_bag_size: int = 0,
        max_bag_duration_ns: int = 0,
        definitions: DefinitionCache | None = None,
        ros_distro: str | None = None,
        custom_data: dict | None = None,
    ):
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression '{compression}' (choose from {sorted(COMPRESSIONS)})")
        self.directory = Path(directory)
        if self.directory.exists() and any(self.directory.iterdir()):
            raise BagError(f"output folder {self.directory} exists and is not empty")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(max_bag_duration_ns)
        self.definitions = definitions or DefinitionCache()
        self.ros_distro = ros_distro or os.environ.get("ROS_DISTRO", "jazzy")
        self.custom_data = custom_data
        self.topics: dict[str, _Topic] = {}
        self.files: list[FileInfo] = []
        self._writer: Writer | None = None
        self._stream: _DirectStream | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._file_start = None
        self._file_end = 0
        self._closed = False
        self._open_file()

    # -- files -------------------------------------------------------------------------------------------------
    @property
    def current_path(self) -> Path:
        return self.directory / self.files[-1].path

    def _open_file(self):
        name = f"{self.directory.name}_{len(self.files)}.mcap"
        self.files.append(FileInfo(path=name))
        self._stream = _DirectStream(self.directory / name)
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=COMPRESSIONS[self.compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schema_ids.clear()
        self._channel_ids.clear()
        self._file_start = None
        self._file_end = 0
        for topic in self.topics.values():
            topic.file_count = 0
            self._register(topic)

    def _register(self, topic: _Topic):
        info = topic.info
        if info.type not in self._schema_ids:
            self._schema_ids[info.type] = self._writer.register_schema(
                name=info.type, encoding="ros2msg", data=topic.definition.encode("utf-8")
            )
        self._channel_ids[info.name] = self._writer.register_channel(
            topic=info.name,
            message_encoding=info.serialization_format,
            schema_id=self._schema_ids[info.type],
            metadata={
                "offered_qos_profiles": qos_yaml.dump_profiles(info.offered_qos_profiles),
                "topic_type_hash": info.type_description_hash,
            },
        )

    def _close_file(self):
        self._writer.add_metadata(
            "rosbag2", {"serialized_metadata": self.metadata().serialized(), "ROS_DISTRO": self.ros_distro}
        )
        self._writer.finish()
        self._stream.close()
        self._writer = None

    def _split_due(self, log_time_ns: int) -> bool:
        if self._file_start is None:
            return False
        if self.max_bag_size > 0 and self._stream.tell() >= self.max_bag_size:
            return True
        return self.max_bag_duration_ns > 0 and log_time_ns - self._file_start >= self.max_bag_duration_ns

    # -- API ---------------------------------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: list[dict] | None = None,
        type_description_hash: str = "",
        serialization_format: str = "cdr",
        definition: str | None = None,
    ) -> None:
        """Declare a topic (once); its type's definition comes from the installed .msg files unless given."""
        if name in self.topics:
            return
        if definition is None:
            definition = self.definitions.full_text(type_name)
        topic = _Topic(
            TopicInfo(
                name=name,
                type=type_name,
                serialization_format=serialization_format,
                offered_qos_profiles=list(offered_qos_profiles or []),
                type_description_hash=type_description_hash or "",
            ),
            definition,
        )
        self.topics[name] = topic
        self._register(topic)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        if self._closed:
            raise BagError("write after close")
        if topic not in self.topics:
            raise BagError(f"write to topic '{topic}' that was not added")
        if self._split_due(log_time_ns):
            self._close_file()
            self._open_file()
        t = self.topics[topic]
        self._writer.add_message(
            channel_id=self._channel_ids[topic],
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=t.info.message_count & 0xFFFFFFFF,
        )
        t.info.message_count += 1
        t.file_count += 1
        f = self.files[-1]
        f.message_count += 1
        if self._file_start is None:
            self._file_start = log_time_ns
        self._file_start = min(self._file_start, log_time_ns)
        self._file_end = max(self._file_end, log_time_ns)
        f.starting_time_ns = self._file_start
        f.duration_ns = self._file_end - self._file_start

    def flush(self) -> None:
        """Close the chunk in progress (compressed, with its message indexes) and hand it to the OS now, full or
        not: after a crash, `recover` reads everything written up to here."""
        if not self._closed and self._writer is not None:
            self._writer.flush()

    def metadata(self) -> BagMetadata:
        files = [f for f in self.files if f.message_count > 0] or self.files[:1]
        start = min((f.starting_time_ns for f in files if f.message_count), default=0)
        end = max((f.starting_time_ns + f.duration_ns for f in files if f.message_count), default=0)
        return BagMetadata(
            storage_identifier="mcap",
            relative_file_paths=[f.path for f in self.files],
            starting_time_ns=start,
            duration_ns=max(0, end - start),
            message_count=sum(f.message_count for f in self.files),
            topics=[t.info for t in self.topics.values()],
            files=list(self.files),
            compression_format="",
            compression_mode="",
            custom_data=self.custom_data,
            ros_distro=self.ros_distro,
        )

    def close(self) -> BagMetadata:
        """Finish the current file (summary, indexes, statistics) and write metadata.yaml. Idempotent."""
        if self._closed:
            return self.metadata()
        self._close_file()
        self._closed = True
        meta = self.metadata()
        meta.write(self.directory)
        return meta

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
