"""Reads rosbag2 MCAP bags (ours and rosbag2's own): a bag directory (with or without metadata.yaml) or a single
.mcap file. Every problem becomes a BagError subclass whose message names the file and what is wrong. Whatever
MCAP allows is read: empty schema texts (std_msgs/msg/Empty), no Statistics record (counts and times from the
indexes), chunks without message indexes, no chunk indexes; messages come in log-time order across chunks and
files however they were written (`Bag.messages`, a merge over the chunk indexes). `recover` scans files that
were never closed (recorder killed) and reports, or rewrites, what is readable.
No rclpy here.
"""

from __future__ import annotations

import datetime
import heapq
import io
import itertools
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame  # the two chunk compressions rosbag2 writes (mcap's own optional dependencies)
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from spray_bag import metadata as bag_metadata
from spray_bag import qos_yaml
from spray_bag.errors import BagError, BagNotFoundError, CorruptBagError, MissingSchemaError, TruncatedBagError
from spray_bag.metadata import BagMetadata, TopicInfo

MAGIC = b"\x89MCAP0\r\n"
RECORD_SIZE_LIMIT = 2**31
_READ_ERRORS = (
    McapError,
    CRCValidationError,
    struct.error,
    ValueError,
    EOFError,
    zlib.error,
    RuntimeError,
    KeyError,
    IndexError,
    MemoryError,
    zstandard.ZstdError,  # lz4's errors are RuntimeErrors
)


def normalize_type(name: str) -> str:
    """'sensor_msgs/Image' -> 'sensor_msgs/msg/Image'; 'pkg/msg/T' unchanged."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


@dataclass
class BagMessage:
    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


def resolve_files(path) -> tuple[Path, list[Path], BagMetadata | None]:
    """(bag directory, its .mcap files in order, metadata.yaml if present)."""
    path = Path(path)
    if path.is_file():
        return path.parent, [path], None
    if not path.is_dir():
        raise BagNotFoundError(f"{path}: no such bag directory or .mcap file")
    meta = None
    if (path / bag_metadata.METADATA_FILE).is_file():
        meta = bag_metadata.read(path)
        if meta.storage_identifier and meta.storage_identifier != "mcap":
            raise BagError(f"{path}: storage '{meta.storage_identifier}' is not supported (only mcap)")
        files = [path / p for p in meta.relative_file_paths]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagNotFoundError(f"{path}: metadata.yaml lists files that are missing: {', '.join(missing)}")
    else:
        files = sorted(path.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
    if not files:
        raise BagNotFoundError(f"{path}: no .mcap file in the bag directory")
    return path, files, meta


def _check_magic(path: Path, fh) -> None:
    size = os.fstat(fh.fileno()).st_size
    head = fh.read(len(MAGIC))
    if head != MAGIC:
        raise CorruptBagError(f"{path}: not an MCAP file (bad magic at the start: {head!r})")
    if size < 2 * len(MAGIC) + 8:
        raise TruncatedBagError(f"{path}: truncated ({size} bytes, no footer)")
    fh.seek(-len(MAGIC), io.SEEK_END)
    if fh.read(len(MAGIC)) != MAGIC:
        raise TruncatedBagError(
            f"{path}: truncated or not closed: no MCAP footer at the end ({size} bytes); the recorder was killed "
            f"or the file was cut; run `recover {path}` to read what is in it"
        )
    fh.seek(0)


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_data(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and CRC-checked (a CRC of 0 means: not computed by the writer)."""
    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise CorruptBagError(f"chunk compression '{chunk.compression}' is not supported (zstd, lz4 or none)")
    if len(data) != chunk.uncompressed_size:
        raise CorruptBagError(f"chunk decompressed to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CorruptBagError(f"chunk CRC mismatch (expected {chunk.uncompressed_crc:#010x})")
    return data


def _chunk_messages(data: bytes, wanted, start_ns, end_ns) -> list[tuple[int, int, int, int, bytes]]:
    """(log time, index, channel id, publish time, data) of the chunk's Message records that pass the filter."""
    out = []
    view = memoryview(data)
    pos, size, index = 0, len(data), 0
    while pos < size:
        if pos + 9 > size:
            raise CorruptBagError(f"chunk record header cut at byte {pos} of {size}")
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        body, pos = pos + 9, pos + 9 + length
        if pos > size:
            raise CorruptBagError(f"chunk record of {length} bytes at byte {body - 9} runs past the chunk ({size})")
        if opcode != Opcode.MESSAGE:
            continue
        if length < _MESSAGE_HEAD.size:
            raise CorruptBagError(f"message record of {length} bytes is shorter than its header")
        channel_id, _, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
        index += 1
        if wanted is not None and channel_id not in wanted:
            continue
        if (start_ns is not None and log_time < start_ns) or (end_ns is not None and log_time >= end_ns):
            continue
        out.append((log_time, index, channel_id, publish_time, bytes(view[body + _MESSAGE_HEAD.size : pos])))
    return out


class McapFile:
    """One MCAP file of a bag, opened through its summary (footer, summary section, statistics)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fh = open(self.path, "rb")
        try:
            _check_magic(self.path, self._fh)
            self._reader = SeekingReader(self._fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
            self.header = self._reader.get_header()
            self.summary = self._reader.get_summary()
        except BagError:
            self.close()
            raise
        except _READ_ERRORS as exc:
            self.close()
            raise CorruptBagError(
                f"{self.path}: footer or summary unreadable ({type(exc).__name__}: {exc}); run `recover {self.path}`"
            ) from exc
        if self.summary is None:
            self.close()
            raise TruncatedBagError(f"{self.path}: no summary section (file not finished); run `recover`")
        self.channels: dict[int, Channel] = dict(self.summary.channels)
        self.schemas: dict[int, Schema] = dict(self.summary.schemas)
        for cid, ch in self.channels.items():
            schema = self.schemas.get(ch.schema_id)
            if schema is None:
                self.close()
                raise MissingSchemaError(
                    f"{self.path}: channel {cid} '{ch.topic}' refers to schema {ch.schema_id} which is not in the file"
                )
            # An empty text is legal: a type without fields (std_msgs/msg/Empty) has an empty definition.
            if not schema.name or schema.encoding not in ("ros2msg", "ros2idl"):
                self.close()
                raise MissingSchemaError(
                    f"{self.path}: schema {schema.id} ('{schema.name}') of topic '{ch.topic}' has no type name "
                    f"or has encoding '{schema.encoding}' (expected ros2msg or ros2idl)"
                )
        # Optional in MCAP: without it, counts and times come from the chunk and message indexes.
        self.statistics: Statistics | None = self.summary.statistics
        self._index_counts: dict[int, int] | None = None

    @property
    def size(self) -> int:
        return self.path.stat().st_size

    def compressions(self) -> set[str]:
        return {ci.compression or "none" for ci in self.summary.chunk_indexes}

    def message_counts(self) -> dict[int, int]:
        """Messages per channel id: the Statistics record, else the message indexes, else a scan."""
        if self.statistics is not None:
            return dict(self.statistics.channel_message_counts)
        if self._index_counts is None:
            self._index_counts = self._count_from_indexes()
        return dict(self._index_counts)

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time of the file's messages, None without messages."""
        st = self.statistics
        if st is not None:
            return (st.message_start_time, st.message_end_time) if st.message_count else None
        if not sum(self.message_counts().values()):
            return None
        if self.summary.chunk_indexes and not self._unindexed_chunks():
            # A chunk index's times bound exactly the messages in its chunk.
            cis = [ci for ci in self.summary.chunk_indexes if self._chunk_has_messages(ci)]
            return min(ci.message_start_time for ci in cis), max(ci.message_end_time for ci in cis)
        times = [m.log_time for m in self.iter_messages()]
        return min(times), max(times)

    def _unindexed_chunks(self) -> bool:
        return any(not ci.message_index_offsets for ci in self.summary.chunk_indexes)

    def _chunk_has_messages(self, ci: ChunkIndex) -> bool:
        return ci.message_index_length > 0 or ci.message_start_time != 0 or ci.message_end_time != 0

    def _count_from_indexes(self) -> dict[int, int]:
        counts: dict[int, int] = {}
        if not self.summary.chunk_indexes or self._unindexed_chunks():
            for m in self.iter_messages():  # messages outside chunks, or chunks without indexes: no shortcut
                counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            return counts
        try:
            for ci in self.summary.chunk_indexes:
                self._fh.seek(min(ci.message_index_offsets.values()))
                block = self._fh.read(ci.message_index_length)
                pos = 0
                while pos + 15 <= len(block):  # opcode u8, length u64, channel u16, records length u32
                    opcode, length, channel_id, records_length = struct.unpack_from("<BQHI", block, pos)
                    if opcode == Opcode.MESSAGE_INDEX:
                        counts[channel_id] = counts.get(channel_id, 0) + records_length // 16
                    pos += 9 + length
        except (OSError, struct.error) as exc:
            raise CorruptBagError(f"{self.path}: message index unreadable: {exc}") from exc
        return counts

    def rosbag2_metadata(self) -> dict:
        """The `rosbag2` metadata record ({} when absent, as in bags from older rosbag2)."""
        try:
            for md in self._reader.iter_metadata():
                if md.name == "rosbag2":
                    return dict(md.metadata)
        except _READ_ERRORS as exc:
            raise CorruptBagError(f"{self.path}: metadata record unreadable: {exc}") from exc
        return {}

    def read_chunk(self, ci: ChunkIndex, wanted: set[int] | None, start_ns: int | None, end_ns: int | None):
        """The messages of one chunk in file order, as (log time, index in the chunk, channel id, publish time,
        data): only the channels in `wanted` (None: all) with log times in [start_ns, end_ns). The chunk is read,
        decompressed and checked (CRC) once; the records of other channels are skipped without a copy."""
        try:
            self._fh.seek(ci.chunk_start_offset + 9)  # past the record's opcode and length
            data = _chunk_data(Chunk.read(ReadDataStream(self._fh)))
            return _chunk_messages(data, wanted, start_ns, end_ns)
        except (CorruptBagError, *_READ_ERRORS) as exc:
            raise CorruptBagError(
                f"{self.path}: corrupt chunk at byte {ci.chunk_start_offset} ({type(exc).__name__}: {exc})"
            ) from exc

    def iter_messages(self, topics=None, start_ns: int | None = None):
        """Messages in file order, for files without chunk indexes (and scans)."""
        try:
            for _, _, msg in self._reader.iter_messages(topics=topics, starting_at=start_ns, log_time_order=False):
                yield msg
        except _READ_ERRORS as exc:
            raise CorruptBagError(f"{self.path}: corrupt chunk ({type(exc).__name__}: {exc})") from exc

    def close(self):
        self._fh.close()


class Bag:
    """bag = Bag('out/run1'); bag.topics -> {name: TopicInfo}; for m in bag.messages(['/a']): ...; bag.close()."""

    def __init__(self, path):
        self.directory, self.paths, self.yaml_metadata = resolve_files(path)
        self.files: list[McapFile] = []
        try:
            for p in self.paths:
                self.files.append(McapFile(p))
        except BagError:
            self.close()
            raise
        yaml_topics = {t.name: t for t in self.yaml_metadata.topics} if self.yaml_metadata else {}
        self.topics: dict[str, TopicInfo] = {}
        self.recorded_hashes: dict[str, set[str]] = {}  # every type hash the bag gives a topic (files, yaml)
        for f in self.files:
            counts = f.message_counts()
            for cid, ch in f.channels.items():
                schema = f.schemas[ch.schema_id]
                info = self.topics.get(ch.topic)
                if info is None:
                    yaml_hash = yaml_topics[ch.topic].type_description_hash if ch.topic in yaml_topics else ""
                    info = TopicInfo(
                        name=ch.topic,
                        type=normalize_type(schema.name),
                        serialization_format=ch.message_encoding,
                        offered_qos_profiles=_parse_qos(f.path, ch),
                        type_description_hash=ch.metadata.get("topic_type_hash", "") or yaml_hash,
                    )
                    self.topics[ch.topic] = info
                    self.recorded_hashes[ch.topic] = {yaml_hash} - {""}
                self.recorded_hashes[ch.topic] |= {ch.metadata.get("topic_type_hash", "")} - {""}
                info.message_count += counts.get(cid, 0)

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def time_range(self) -> tuple[int, int]:
        """(first, last) log time of the bag's messages; (0, 0) for a bag without messages."""
        ranges = [r for r in (f.time_range() for f in self.files) if r is not None]
        return (min(r[0] for r in ranges), max(r[1] for r in ranges)) if ranges else (0, 0)

    def definition(self, topic: str) -> tuple[str, str]:
        """(schema encoding, schema text) of a topic."""
        for f in self.files:
            for ch in f.channels.values():
                if ch.topic == topic:
                    s = f.schemas[ch.schema_id]
                    return s.encoding, s.data.decode("utf-8", "replace")
        raise KeyError(topic)

    def messages(self, topics=None, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[BagMessage]:
        """The messages of the selected topics with log times in [start_ns, end_ns), in log-time order across
        all files (equal times in file order), whatever order they were written in.

        A time-ordered merge over the chunk indexes: a chunk is read when the earliest log time it may hold
        is the next one due, so only chunks that overlap in time are in memory at once (for a bag written
        in log-time order: one). Files without chunk indexes are read in their own order."""
        selected = None if topics is None else set(topics)
        heap: list = []  # (log time, 0 = chunk to open / 1 = message, file, offset, index, payload)
        for fi, f in enumerate(self.files):
            wanted = None if selected is None else {c for c, ch in f.channels.items() if ch.topic in selected}
            if not f.summary.chunk_indexes:
                it = iter(f.iter_messages(topics=None if selected is None else list(selected), start_ns=start_ns))
                _push_linear(heap, fi, it, end_ns)
                continue
            for ci in f.summary.chunk_indexes:
                if not _chunk_may_match(ci, wanted, start_ns, end_ns):
                    continue
                heapq.heappush(heap, (ci.message_start_time, 0, fi, ci.chunk_start_offset, 0, (ci, wanted)))
        while heap:
            log_time, kind, fi, offset, index, payload = heapq.heappop(heap)
            f = self.files[fi]
            if kind == 0:
                ci, wanted = payload
                for m_time, m_index, cid, pub_time, data in f.read_chunk(ci, wanted, start_ns, end_ns):
                    heapq.heappush(heap, (m_time, 1, fi, offset, m_index, (cid, pub_time, data)))
                continue
            if kind == 2:  # a file without chunk indexes: its next message
                msg, it = payload
                cid, pub_time, data = msg.channel_id, msg.publish_time, msg.data
                _push_linear(heap, fi, it, end_ns)
            else:
                cid, pub_time, data = payload
            topic = f.channels[cid].topic
            yield BagMessage(topic, self.topics[topic].type, data, log_time, pub_time)

    def close(self):
        for f in self.files:
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _chunk_may_match(ci: ChunkIndex, wanted: set[int] | None, start_ns, end_ns) -> bool:
    if start_ns is not None and ci.message_end_time < start_ns:
        return False
    if end_ns is not None and ci.message_start_time >= end_ns:
        return False
    if wanted is None or not ci.message_index_offsets:  # no message indexes: membership unknown until read
        return True
    return not wanted.isdisjoint(ci.message_index_offsets)


_linear_order = itertools.count()


def _push_linear(heap: list, fi: int, it, end_ns) -> None:
    for msg in it:
        if end_ns is None or msg.log_time < end_ns:
            heapq.heappush(heap, (msg.log_time, 2, fi, next(_linear_order), 0, (msg, it)))
            return


def _parse_qos(path: Path, ch: Channel) -> list[dict]:
    try:
        return qos_yaml.parse_profiles(ch.metadata.get("offered_qos_profiles", ""))
    except (ValueError, TypeError, AttributeError) as exc:
        raise CorruptBagError(f"{path}: offered_qos_profiles of '{ch.topic}' unreadable: {exc}") from exc


# -- info -------------------------------------------------------------------------------------------------------
def _fmt_time(ns: int) -> str:
    t = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.UTC)
    return f"{t.strftime('%b %d %Y %H:%M:%S')}.{(ns // 1_000_000) % 1000:03d} ({ns // 10**9}.{ns % 10**9:09d})"


def _fmt_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return str(n)


def info_dict(path) -> dict:
    with Bag(path) as bag:
        start, end = bag.time_range()
        distro = ""
        for f in bag.files:
            distro = f.rosbag2_metadata().get("ROS_DISTRO", "") or distro
        if not distro and bag.yaml_metadata is not None:
            distro = bag.yaml_metadata.ros_distro
        return {
            "files": [str(p.name) for p in bag.paths],
            "size": sum(f.size for f in bag.files),
            "storage_id": "mcap",
            "ros_distro": distro,
            "start_ns": start,
            "end_ns": end,
            "duration_ns": end - start,
            "message_count": bag.message_count,
            "compression": sorted(set().union(*(f.compressions() for f in bag.files))),
            "topics": [
                {
                    "name": t.name,
                    "type": t.type,
                    "count": t.message_count,
                    "serialization_format": t.serialization_format,
                    "qos": t.offered_qos_profiles,
                    "type_hash": t.type_description_hash,
                }
                for t in sorted(bag.topics.values(), key=lambda t: t.name)
            ],
        }


def info_text(path) -> str:
    d = info_dict(path)
    lines = [
        f"Files:             {d['files'][0]}",
        *[f"                   {n}" for n in d["files"][1:]],
        f"Bag size:          {_fmt_size(d['size'])}",
        "Storage id:        mcap",
        f"ROS Distro:        {d['ros_distro'] or 'unknown'}",
        f"Duration:          {d['duration_ns'] // 10**9}.{d['duration_ns'] % 10**9:09d}s",
        f"Start:             {_fmt_time(d['start_ns'])}",
        f"End:               {_fmt_time(d['end_ns'])}",
        f"Messages:          {d['message_count']}",
        f"Chunk compression: {', '.join(d['compression']) or 'none'}",
    ]
    topics = d["topics"]
    for i, t in enumerate(topics):
        head = "Topic information: " if i == 0 else "                   "
        lines.append(
            f"{head}Topic: {t['name']} | Type: {t['type']} | Count: {t['count']} | "
            f"Serialization Format: {t['serialization_format']}"
        )
    if not topics:
        lines.append("Topic information: ")
    return "\n".join(lines)


# -- recover ----------------------------------------------------------------------------------------------------
@dataclass
class FileRecovery:
    path: str
    size: int
    complete: bool
    messages: int = 0
    bytes_read: int = 0
    error: str = ""
    counts: dict = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0


@dataclass
class RecoveryReport:
    files: list[FileRecovery]

    @property
    def messages(self) -> int:
        return sum(f.messages for f in self.files)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.files:
            for k, v in f.counts.items():
                out[k] = out.get(k, 0) + v
        return out

    def text(self) -> str:
        lines = []
        for f in self.files:
            state = "complete (footer and summary present)" if f.complete else "NOT closed properly"
            lines.append(f"{f.path}: {state}; {f.size} bytes, {f.bytes_read} readable")
            lines.append(
                f"  messages recovered: {f.messages}"
                + (f" ({(f.end_ns - f.start_ns) / 1e9:.3f} s, up to {f.end_ns})" if f.messages else "")
            )
            if f.error and f.bytes_read >= f.size and f.error.startswith("EndOfFile"):
                lines.append(
                    f"  lost after byte {f.bytes_read}: the file ends after a complete record; the chunk "
                    "that was still being filled in memory and the summary are lost"
                )
            elif f.error:
                lines.append(
                    f"  lost after byte {f.bytes_read}: {f.error}; the rest of the file "
                    f"({f.size - f.bytes_read} bytes), the unfinished chunk and the summary are lost"
                )
            for topic, n in sorted(f.counts.items()):
                lines.append(f"    {topic}: {n}")
        lines.append(f"total messages recovered: {self.messages}")
        return "\n".join(lines)


def scan_file(path: Path, sink=None) -> FileRecovery:
    """Linear scan with CRC checks up to the first bad record. `sink(schema, channel, message)` gets each
    readable message."""
    path = Path(path)
    rec = FileRecovery(path=str(path), size=path.stat().st_size, complete=False)
    with open(path, "rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            rec.error = "not an MCAP file (bad magic at the start)"
            return rec
        fh.seek(0)
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT, emit_chunks=True)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        records = reader.records
        try:
            for record in records:
                batch = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                for r in batch:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        ch = channels.get(r.channel_id)
                        if ch is None:
                            raise CorruptBagError(f"message on unknown channel {r.channel_id}")
                        rec.counts[ch.topic] = rec.counts.get(ch.topic, 0) + 1
                        rec.messages += 1
                        rec.start_ns = r.log_time if rec.messages == 1 else min(rec.start_ns, r.log_time)
                        rec.end_ns = max(rec.end_ns, r.log_time)
                        if sink is not None:
                            sink(schemas.get(ch.schema_id), ch, r)
                    elif isinstance(r, Footer):
                        rec.complete = True
                rec.bytes_read = fh.tell() if rec.complete else _position(reader, fh)
        except (BagError, *_READ_ERRORS) as exc:
            rec.error = f"{type(exc).__name__}: {exc}"
    if rec.complete:
        rec.bytes_read = rec.size
    return rec


def _position(reader, fh) -> int:
    stream = getattr(reader, "_stream", None)
    return int(getattr(stream, "count", fh.tell()))


def recover(path, output=None, compression: str = "zstd") -> RecoveryReport:
    """Scan every .mcap of a bag (directory or file); with `output`, write what was read to a new, closed bag."""
    path = Path(path)
    if path.is_file():
        paths = [path]
    elif path.is_dir():
        paths = sorted(path.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
        if not paths:
            raise BagNotFoundError(f"{path}: no .mcap file in the bag directory")
    else:
        raise BagNotFoundError(f"{path}: no such bag directory or .mcap file")
    writer = None
    if output is not None:
        from spray_bag.writer import BagWriter

        writer = BagWriter(output, compression=compression)

    def sink(schema, ch, msg):
        if ch.topic not in writer.topics:
            writer.add_topic(
                ch.topic,
                normalize_type(schema.name) if schema else "unknown/msg/Unknown",
                qos_yaml.parse_profiles(ch.metadata.get("offered_qos_profiles", "")),
                ch.metadata.get("topic_type_hash", ""),
                ch.message_encoding,
                definition=schema.data.decode("utf-8", "replace") if schema else "",
            )
        writer.write(ch.topic, msg.data, msg.log_time, msg.publish_time)

    report = RecoveryReport([scan_file(p, sink if writer is not None else None) for p in paths])
    if writer is not None:
        writer.close()
    return report
