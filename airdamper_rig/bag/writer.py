"""Crash-safe rosbag2 writing (mcap or sqlite3), with optional splitting by size or duration.

rosbags' own Writer only makes a bag readable at ``close()`` (metadata.yaml, the MCAP footer, the sqlite
commit). A recorder killed with SIGKILL must still leave a bag, so :class:`BagWriter` reuses rosbags'
storage writers but keeps the bag readable on disk after every :meth:`BagWriter.flush`:

- mcap: each flush writes the pending chunk, its message indexes and a footer (summary offset 0, which
  readers answer by scanning), in one ``pwrite`` over the previous footer; ``close()`` adds the summary.
- sqlite3: rollback journal, no cache spill (the database file only changes at commit), one commit per flush.
- metadata.yaml is rewritten atomically (temp file + rename) after each flush with what is on disk.

A SIGKILL therefore loses at most the messages since the last flush (the caller flushes every ~0.5 s).
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import BytesIO, StringIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
    Qos,
)
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapWriter, write_record, write_string, write_uint32, write_uint64
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from ruamel.yaml import YAML

from airdamper_rig.bag.errors import BagError

STORAGES = {"mcap": ".mcap", "sqlite3": ".db3"}
METADATA_VERSION = 9
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _yaml_text(data: Any) -> str:
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump(data, stream)
    return stream.getvalue()


def qos_text(profiles: Sequence[Qos]) -> str:
    """offered_qos_profiles as the storage files hold it (rosbag2 v9 YAML text)."""
    return _yaml_text(dump_qos_v9(list(profiles))).strip() if profiles else ""


class _OffsetBuffer(BytesIO):
    """A BytesIO whose ``tell()`` is a file offset, so rosbags' chunk index offsets come out right."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:
        return self.base + super().tell()


def _footer() -> bytes:
    rec = BytesIO()
    write_uint64(rec, 0)  # no summary section: readers scan the data section
    write_uint64(rec, 0)
    write_uint32(rec, 0)
    out = BytesIO()
    write_record(out, 0x02, rec)
    out.write(MCAP_MAGIC)
    return out.getvalue()


class _McapFile(McapWriter):
    """rosbags' MCAP storage writer on a file of our naming, ending in a valid footer after every flush."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.bio = path.open("xb")
        self.bio.write(MCAP_MAGIC)
        rec = BytesIO()
        write_string(rec, "ros2")
        write_string(rec, "airdamper_rig")
        write_record(self.bio, 0x01, rec)
        self.bio.flush()
        self.footer_offset = self.bio.tell()
        os.pwrite(self.bio.fileno(), _footer(), self.footer_offset)
        super_init_fields(self)

    def close_chunk(self) -> None:
        """Write the pending chunk + indexes + footer over the old footer in one system call."""
        real = self.bio
        buffer = _OffsetBuffer(self.footer_offset)
        self.bio = buffer  # type: ignore[assignment]  # rosbags types bio as its file; a buffer stands in
        try:
            McapWriter.close_chunk(self)
            data = buffer.getvalue()
        finally:
            self.bio = real
        os.pwrite(real.fileno(), data + _footer(), self.footer_offset)
        self.footer_offset += len(data)

    def flush(self) -> None:
        if self.chunk.bio.tell():
            self.close_chunk()

    def size_bytes(self) -> int:
        return self.footer_offset + self.chunk.bio.tell()

    def close(self, version: int, metadata: str) -> None:
        self.flush()
        self.bio.seek(self.footer_offset)
        self.bio.truncate()
        McapWriter.close(self, version, metadata)


def super_init_fields(writer: McapWriter) -> None:
    """The state rosbags' McapWriter.__init__ sets up after opening its file (uncompressed chunks)."""
    from collections import defaultdict

    from rosbags.rosbag2.storage_mcap import PendingChunk

    writer.schemas = []
    writer.channels = []
    writer.chunks = []
    writer.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
    writer.compression = ""
    writer.compressor = lambda x: x
    writer.message_start_time = 2**63 - 1
    writer.message_end_time = 0
    writer.channel_stats = {}


class _Sqlite3File(Sqlite3Writer):
    """rosbags' sqlite3 storage writer on a file of our naming, committed at every flush."""

    def __init__(self, path: Path) -> None:
        if path.exists():
            raise BagError(f"{path} exists already, not overwriting")
        self.path = path
        self.conn = sqlite3.connect(f"file:{path}", uri=True)
        self.conn.executescript(self.SQLITE_SCHEMA)
        self.conn.execute("PRAGMA journal_mode=DELETE")
        self.conn.execute("PRAGMA cache_spill=OFF")
        self.conn.execute("PRAGMA synchronous=OFF")  # process crashes are safe; power loss is not the case
        self.cursor = self.conn.cursor()
        self.bytes_written = 0  # message bytes (the empty schema is ~30 kB of pages)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        super().write(connection, timestamp, data)
        self.bytes_written += len(data) + 24

    def flush(self) -> None:
        self.conn.commit()

    def size_bytes(self) -> int:
        return self.bytes_written


@dataclass
class _TopicState:
    connection: Connection
    qos: str
    count: int = 0  # messages on disk (flushed), whole bag


@dataclass
class _FileState:
    name: str
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    count: int = 0
    flushed: dict[str, int] = field(default_factory=dict)  # start, end, count as of the last flush


def _file_entry(state: _FileState) -> dict[str, Any]:
    count = state.flushed.get("count", 0)
    start = state.flushed["start"] if count else 0
    return {
        "path": state.name,
        "starting_time": {"nanoseconds_since_epoch": start},
        "duration": {"nanoseconds": state.flushed["end"] - start if count else 0},
        "message_count": count,
    }


class BagWriter:
    """Writes one rosbag2 bag directory that stays readable on disk after every :meth:`flush`.

    ``max_bag_size_bytes`` / ``max_bag_duration_s`` (0 = off) start a new storage file when reached;
    timestamps [ns] are clamped to be non-decreasing (scanning MCAP readers need time order).
    """

    def __init__(
        self,
        path: Path,
        *,
        storage: str = "mcap",
        max_bag_size_bytes: int = 0,
        max_bag_duration_s: float = 0.0,
        ros_distro: str = "jazzy",
    ) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if max_bag_size_bytes < 0 or max_bag_duration_s < 0:
            raise BagError("max_bag_size_bytes and max_bag_duration_s must be >= 0 (0 = no split)")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag directory {self.path} exists already; choose a new output directory")
        self.path.mkdir(parents=True)
        self.storage = storage
        self.max_bag_size_bytes = int(max_bag_size_bytes)
        self.max_bag_duration_ns = int(max_bag_duration_s * 1e9)
        self.ros_distro = ros_distro
        self._topics: list[_TopicState] = []
        self._pending: dict[int, int] = {}  # connection id -> messages written since the last flush
        self._files: list[_FileState] = []
        self._file: _McapFile | _Sqlite3File | None = None
        self._last_ns = 0
        self._closed = False
        self._open_file()
        self._write_metadata()

    # -- topics and messages -------------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        msgtype: str,
        *,
        msgdef: str = "",
        rihs01: str = "",
        offered_qos_profiles: Sequence[Qos] = (),
        serialization_format: str = "cdr",
    ) -> Connection:
        """Register a topic; returns the connection to pass to :meth:`write`."""
        if any(t.connection.topic == name for t in self._topics):
            raise BagError(f"topic {name} is already in the bag")
        connection = Connection(
            id=len(self._topics) + 1,
            topic=name,
            msgtype=msgtype,
            msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
            digest=rihs01,
            msgcount=0,
            ext=ConnectionExtRosbag2(serialization_format, list(offered_qos_profiles)),
            owner=self,
        )
        state = _TopicState(connection, qos_text(offered_qos_profiles))
        self._topics.append(state)
        self._pending[connection.id] = 0
        self._register(state)
        return connection

    def _register(self, state: _TopicState) -> None:
        assert self._file is not None
        if state.connection.msgtype not in {t.connection.msgtype for t in self._topics[: self._index(state)]}:
            self._file.add_msgtype(state.connection)
        self._file.add_connection(state.connection, state.qos)

    def _index(self, state: _TopicState) -> int:
        return next(i for i, t in enumerate(self._topics) if t is state)

    def write(self, connection: Connection, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message (CDR bytes as received) stamped ``timestamp_ns``."""
        if self._closed or self._file is None:
            raise BagError(f"bag {self.path} is closed")
        ts = max(int(timestamp_ns), self._last_ns)
        self._last_ns = ts
        current = self._files[-1]
        if current.count and self._split_due(current, ts):
            self._next_file()
            current = self._files[-1]
        self._file.write(connection, ts, data)
        current.start_ns = min(current.start_ns, ts)
        current.end_ns = max(current.end_ns, ts)
        current.count += 1
        self._pending[connection.id] += 1

    def _split_due(self, current: _FileState, ts: int) -> bool:
        assert self._file is not None
        by_size = self.max_bag_size_bytes and self._file.size_bytes() >= self.max_bag_size_bytes
        by_time = self.max_bag_duration_ns and ts - current.start_ns >= self.max_bag_duration_ns
        return bool(by_size or by_time)

    # -- files ---------------------------------------------------------------------------------------------
    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self._files)}{STORAGES[self.storage]}"
        path = self.path / name
        self._file = _McapFile(path) if self.storage == "mcap" else _Sqlite3File(path)
        self._files.append(_FileState(name))
        for state in self._topics:
            self._register(state)

    def _next_file(self) -> None:
        assert self._file is not None
        self._file.close(METADATA_VERSION, self._metadata_text(inner=True))
        self._mark_flushed()
        self._open_file()
        self._write_metadata()

    def flush(self) -> None:
        """Make everything written so far readable on disk (storage file, then metadata.yaml)."""
        if self._closed or self._file is None:
            return
        self._file.flush()
        self._mark_flushed()
        self._write_metadata()

    def _mark_flushed(self) -> None:
        for state in self._topics:
            state.count += self._pending[state.connection.id]
            self._pending[state.connection.id] = 0
        current = self._files[-1]
        current.flushed = {"start": current.start_ns, "end": current.end_ns, "count": current.count}

    def close(self) -> None:
        """Finish the bag: full MCAP summary / final commit, and the final metadata.yaml."""
        if self._closed or self._file is None:
            return
        self._mark_flushed()
        self._file.close(METADATA_VERSION, self._metadata_text(inner=True))
        self._file = None
        self._closed = True
        self._write_metadata()

    # -- metadata ------------------------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Messages on disk as of the last flush."""
        return sum(t.count for t in self._topics)

    @property
    def topic_counts(self) -> dict[str, int]:
        return {t.connection.topic: t.count + self._pending[t.connection.id] for t in self._topics}

    def _metadata(self) -> dict[str, Any]:
        files = [f for f in self._files if f.flushed.get("count", 0) or f is self._files[0]]
        starts = [f.flushed["start"] for f in files if f.flushed.get("count")]
        ends = [f.flushed["end"] for f in files if f.flushed.get("count")]
        start = min(starts) if starts else 0
        duration = max(ends) - start if ends else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": self.storage,
            "relative_file_paths": [f.name for f in files],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.connection.topic,
                        "type": t.connection.msgtype,
                        "serialization_format": _rosbag2_ext(t.connection).serialization_format,
                        "offered_qos_profiles": dump_qos_v9(_rosbag2_ext(t.connection).offered_qos_profiles),
                        "type_description_hash": t.connection.digest,
                    },
                    "message_count": t.count,
                }
                for t in self._topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [_file_entry(f) for f in files],
            "custom_data": None,
            "ros_distro": self.ros_distro,
        }

    def _metadata_text(self, *, inner: bool = False) -> str:
        data = self._metadata()
        return _yaml_text(data).strip() if inner else _yaml_text({"rosbag2_bagfile_information": data})

    def _write_metadata(self) -> None:
        target = self.path / "metadata.yaml"
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(self._metadata_text(), "utf8")
        os.replace(tmp, target)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _rosbag2_ext(connection: Connection) -> ConnectionExtRosbag2:
    """The rosbag2 extension of a connection this writer made (rosbags types it as rosbag1 or rosbag2)."""
    ext = connection.ext
    if not isinstance(ext, ConnectionExtRosbag2):
        raise BagError(f"{connection.topic}: not a rosbag2 connection")
    return ext
