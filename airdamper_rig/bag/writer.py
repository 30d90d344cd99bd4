"""Crash-safe, disk-full-safe rosbag2 writing (mcap or sqlite3) in batches, with optional splitting.

:meth:`BagWriter.write` only appends to the pending batch (no I/O). :meth:`BagWriter.flush` stores the
batch and leaves the bag readable on disk:

- mcap: one chunk + its message indexes + a footer (summary offset 0: readers scan) written in one
  ``pwrite`` over the previous footer (airdamper_rig.bag.mcap.McapAppender); ``close()`` adds the summary
  and rosbag2's ``rosbag2`` metadata record, as rosbag2 Jazzy's mcap plugin does.
- sqlite3: rollback journal, no cache spill (the database file only changes at commit), one
  ``executemany`` + commit per flush.
- metadata.yaml is rewritten atomically (temp file + rename) after each flush with what is on disk.

A SIGKILL loses at most the messages since the last flush. Disk full: a batch that does not fit is
stored in halves down to single messages, so everything that fits is kept; then the writer releases a
small reserve file it holds in the bag directory so the final metadata.yaml fits, and raises
:class:`DiskFullBagError` with one line saying what was kept. Nothing is written after that.
"""

from __future__ import annotations

import contextlib
import functools
import sqlite3
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from rosbags.interfaces import Qos

from airdamper_rig.bag import mcap
from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.metadata import (
    METADATA_VERSION,
    ROS_DISTRO,
    FileEntry,
    TopicEntry,
    bag_metadata,
    write_metadata,
    yaml_text,
)

_T = TypeVar("_T")
STORAGES = {"mcap": ".mcap", "sqlite3": ".db3"}
LIBRARY = "airdamper_rig"
RESERVE_NAME = ".airdamper_reserve"
RESERVE_BYTES = 256 * 1024  # room for the last metadata.yaml once the disk is full
SQLITE_SCHEMA_VERSION = 4


class DiskFullBagError(BagError):
    """The disk filled up; ``str()`` says what the bag kept. The bag on disk is complete and readable."""


def qos_text(profiles: Sequence[Qos]) -> str:
    """offered_qos_profiles as the storage files hold it (rosbag2 v9 YAML text)."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return yaml_text(dump_qos_v9(list(profiles))).strip() if profiles else ""


@dataclass
class Topic:
    """A recorded topic: its id in every storage file, definition, offered QoS and count on disk."""

    id: int
    name: str
    msgtype: str
    msgdef: str
    rihs01: str
    offered_qos_profiles: list[Qos]
    serialization_format: str = "cdr"
    count: int = 0  # messages stored (whole bag)


@dataclass
class _FileStats:
    name: str
    start_ns: int = 0
    end_ns: int = 0
    count: int = 0

    def add(self, batch: mcap.Batch) -> None:
        if not self.count:
            self.start_ns = int(batch.stamps_ns[0])
        self.end_ns = int(batch.stamps_ns[-1])
        self.count += len(batch)


class _McapStorage:
    """One .mcap file: schemas/channels appended as topics come, one chunk per stored batch."""

    def __init__(self, path: Path, compression: str = "", level: int = 3) -> None:
        self.compression, self.level = compression, level
        self.file = mcap.McapAppender(path, LIBRARY)
        self.schemas: dict[str, int] = {}
        self.schema_records: list[bytes] = []
        self.channel_records: list[bytes] = []
        self.chunks: list[mcap.ChunkInfo] = []
        self.size_bytes = self.file.end

    def add_topic(self, topic: Topic) -> None:
        data = b""
        if topic.msgtype not in self.schemas:
            self.schemas[topic.msgtype] = len(self.schemas) + 1
            rec = mcap.schema(self.schemas[topic.msgtype], topic.msgtype, "ros2msg", topic.msgdef)
            self.schema_records.append(rec)
            data += rec
        metadata = {
            "offered_qos_profiles": qos_text(topic.offered_qos_profiles),
            "topic_type_hash": topic.rihs01,
        }
        rec = mcap.channel(
            topic.id, self.schemas[topic.msgtype], topic.name, topic.serialization_format, metadata
        )
        self.channel_records.append(rec)
        self.file.append(data + rec)

    def store(self, batch: mcap.Batch) -> None:
        data, info = mcap.chunk_with_indexes(batch, self.file.end, self.compression, self.level)
        self.file.append(data)
        self.chunks.append(info)
        self.size_bytes = self.file.end

    def close(self, metadata_yaml: str) -> None:
        meta = mcap.metadata_record("rosbag2", {"serialized_metadata": metadata_yaml})
        tail = mcap.summary(
            self.file.end + len(meta), self.schema_records, self.channel_records, self.chunks,
            [(self.file.end, len(meta), "rosbag2")],
        )  # fmt: skip
        self.file.finish(meta + tail)


class _Sqlite3Storage:
    """One .db3 file with rosbag2 Jazzy's schema; one transaction per stored batch."""

    SCHEMA = f"""
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
    CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
      serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
      type_description_hash TEXT NOT NULL);
    CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
      encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
      data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    INSERT INTO schema(schema_version, ros_distro) VALUES ({SQLITE_SCHEMA_VERSION}, '{ROS_DISTRO}');
    """

    def __init__(self, path: Path) -> None:
        if path.exists():
            raise BagError(f"{path} exists already, not overwriting")
        self.conn = sqlite3.connect(f"file:{path}", uri=True, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode=DELETE")
        self.conn.execute("PRAGMA cache_spill=OFF")
        self.conn.execute("PRAGMA synchronous=OFF")  # process crashes are safe; power loss is not the case
        self._transaction(lambda: [self.conn.execute(sql) for sql in self.SCHEMA.split(";") if sql.strip()])
        self.types: set[str] = set()
        self.size_bytes = 0  # message bytes (the empty schema is ~30 kB of pages)
        self.last_rows: list[int] = []

    def _transaction(self, body: object) -> None:
        try:
            self.conn.execute("BEGIN")
            body()  # type: ignore[operator]
            self.conn.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            if "full" in str(exc):  # SQLITE_FULL: "database or disk is full"
                raise mcap.DiskFullError(28, str(exc)) from None
            raise BagError(f"sqlite3 storage: {exc}") from None

    def add_topic(self, topic: Topic) -> None:
        def insert() -> None:
            if topic.msgtype not in self.types:
                self.conn.execute(
                    "INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                    "type_description_hash) VALUES(?, ?, ?, ?)",
                    (topic.msgtype, "ros2msg", topic.msgdef, topic.rihs01),
                )
            self.conn.execute(
                "INSERT INTO topics VALUES(?, ?, ?, ?, ?, ?)",
                (topic.id, topic.name, topic.msgtype, topic.serialization_format,
                 qos_text(topic.offered_qos_profiles), topic.rihs01),
            )  # fmt: skip

        self._transaction(insert)
        self.types.add(topic.msgtype)

    def store(self, batch: mcap.Batch) -> None:
        rows = zip(batch.channels.tolist(), batch.stamps_ns.tolist(), batch.payloads, strict=True)
        self._transaction(
            lambda: self.conn.executemany(
                "INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)", rows
            )
        )
        self.size_bytes += sum(map(len, batch.payloads)) + 24 * len(batch)

    def close(self, metadata_yaml: str) -> None:
        try:
            self._transaction(
                lambda: self.conn.execute(
                    "INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)",
                    (METADATA_VERSION, metadata_yaml),
                )
            )
        finally:
            self.conn.close()


@dataclass
class _Pending:
    """The batch being gathered: three appends per message, nothing else."""

    channels: array[int] = field(default_factory=lambda: array("H"))
    stamps_ns: array[int] = field(default_factory=lambda: array("q"))
    payloads: list[bytes] = field(default_factory=list)

    def take(self, last_ns: int) -> mcap.Batch:
        """The batch in time order (stable), stamps clamped to be non-decreasing from ``last_ns``."""
        channels = np.frombuffer(self.channels, dtype=np.uint16).copy()
        stamps = np.frombuffer(self.stamps_ns, dtype=np.int64).copy()
        payloads = self.payloads
        self.channels, self.stamps_ns, self.payloads = array("H"), array("q"), []
        if stamps.size > 1 and np.any(np.diff(stamps) < 0):
            order = np.argsort(stamps, kind="stable")
            channels, stamps = channels[order], stamps[order]
            payloads = [payloads[i] for i in order.tolist()]
        np.maximum.accumulate(np.maximum(stamps, last_ns), out=stamps)
        return mcap.Batch(channels, stamps, payloads)


class BagWriter:
    """Writes one rosbag2 bag directory that stays readable on disk after every :meth:`flush`.

    ``max_bag_size_bytes`` / ``max_bag_duration_s`` (0 = off) start a new storage file at a flush once
    reached; timestamps [ns] are kept non-decreasing (scanning MCAP readers need time order).
    """

    def __init__(
        self,
        path: Path,
        *,
        storage: str = "mcap",
        max_bag_size_bytes: int = 0,
        max_bag_duration_s: float = 0.0,
        ros_distro: str = ROS_DISTRO,
        chunk_compression: str = "",
        compression_level: int = 3,
    ) -> None:
        """``chunk_compression``: '' (rosbag2's default), 'zstd' or 'lz4' MCAP chunks (mcap storage only)."""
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
        self.chunk_compression = (chunk_compression, compression_level)
        self.topics: list[Topic] = []
        self.pending = _Pending()
        self.received = 0  # messages handed to write()/write_batch() so far
        self._files: list[_FileStats] = []
        self._file: _McapStorage | _Sqlite3Storage | None = None
        self._last_ns = 0
        self._closed = False
        self.failure = ""
        self._stored_before = 0
        self._reserve = self.path / RESERVE_NAME
        self._reserve.write_bytes(b"\0" * RESERVE_BYTES)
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
    ) -> Topic:
        """Register a topic; returns it (``.id`` is the channel id to pass to :meth:`write`)."""
        if any(t.name == name for t in self.topics):
            raise BagError(f"topic {name} is already in the bag")
        self._check_open()
        topic = Topic(len(self.topics) + 1, name, msgtype, msgdef, rihs01, list(offered_qos_profiles),
                      serialization_format)  # fmt: skip
        file = self._file
        assert file is not None
        self._guard(lambda: file.add_topic(topic))
        self.topics.append(topic)
        return topic

    def write(self, topic: Topic | int, timestamp_ns: int, data: bytes) -> None:
        """Queue one serialized message (CDR bytes as received) stamped ``timestamp_ns``."""
        self.pending.channels.append(topic if isinstance(topic, int) else topic.id)
        self.pending.stamps_ns.append(int(timestamp_ns))
        self.pending.payloads.append(bytes(data))

    def _check_open(self) -> None:
        if self.failure:
            raise DiskFullBagError(self.failure)
        if self._closed or self._file is None:
            raise BagError(f"bag {self.path} is closed")

    # -- files ---------------------------------------------------------------------------------------------
    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self._files)}{STORAGES[self.storage]}"
        path = self.path / name

        def create() -> _McapStorage | _Sqlite3Storage:
            if self.storage == "mcap":
                return _McapStorage(path, *self.chunk_compression)
            return _Sqlite3Storage(path)

        file = self._guard(create)
        self._file = file
        self._files.append(_FileStats(name))
        for topic in self.topics:
            self._guard(functools.partial(file.add_topic, topic))

    def _split_due(self) -> bool:
        current = self._files[-1]
        if not current.count:
            return False
        assert self._file is not None
        by_size = self.max_bag_size_bytes and self._file.size_bytes >= self.max_bag_size_bytes
        by_time = self.max_bag_duration_ns and current.end_ns - current.start_ns >= self.max_bag_duration_ns
        return bool(by_size or by_time)

    def _close_file(self) -> None:
        file = self._file
        assert file is not None
        self._guard(lambda: file.close(yaml_text(self._metadata()).strip()))

    def flush(self) -> None:
        """Store the pending batch and make the bag readable on disk (storage file, then metadata.yaml).

        Raises :class:`DiskFullBagError` (once) when the disk filled up; the bag keeps everything that fit.
        """
        if self._closed or self.failure:
            self.pending = _Pending()
            return
        n = len(self.pending.payloads)
        self.received += n
        self._stored_before = self.message_count  # the messages of earlier flushes
        if n:
            batch = self.pending.take(self._last_ns)
            self._last_ns = int(batch.stamps_ns[-1])
            if self._split_due():
                self._close_file()
                self._open_file()
            self._store(batch)
        self._guard(self._write_metadata)

    def _store(self, batch: mcap.Batch) -> None:
        """Store a batch; on disk full, store what fits (halves, down to single messages), then fail."""
        assert self._file is not None
        try:
            self._file.store(batch)
        except mcap.DiskFullError:
            if len(batch) == 1:
                self._disk_full()
            half = len(batch) // 2
            self._store(batch[:half])
            self._store(batch[half:])
            return
        self._count(batch)

    def _count(self, batch: mcap.Batch) -> None:
        self._files[-1].add(batch)
        ids, counts = np.unique(batch.channels, return_counts=True)
        for cid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            self.topics[cid - 1].count += n

    def _guard(self, action: Callable[[], _T]) -> _T:
        try:
            return action()
        except OSError as exc:
            if isinstance(exc, mcap.DiskFullError) or exc.errno in {28, 122, 27}:  # ENOSPC, EDQUOT, EFBIG
                self._disk_full()
            raise

    def _disk_full(self) -> None:
        """Keep the bag as it is on disk, make room for its metadata, refuse everything after."""
        self.received += len(self.pending.payloads)
        self.pending = _Pending()
        kept = self.message_count
        self._reserve.unlink(missing_ok=True)
        self.failure = (
            f"disk full: bag {self.path} stopped recording and is readable; it keeps all "
            f"{self._stored_before} messages written before and {kept - self._stored_before} of the write "
            f"that failed: {kept} of the {self.received} messages received"
        )
        try:
            self._write_metadata()
        except OSError:
            self.failure += " (metadata.yaml is stale: run `airdamper bag reindex` after freeing space)"
        if self._file is not None:
            self._file_closed_after_failure()
        raise DiskFullBagError(self.failure)

    def _file_closed_after_failure(self) -> None:
        file, self._file = self._file, None
        if isinstance(file, _McapStorage):
            file.file.close()
        elif isinstance(file, _Sqlite3Storage):
            file.conn.close()

    def close(self) -> None:
        """Finish the bag: full MCAP summary / final commit, the final metadata.yaml, no reserve file."""
        if self._closed:
            return
        try:
            if not self.failure:
                self.flush()
                self._close_file()
        finally:
            self._closed = True
            self._file = None
            self._reserve.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                self._write_metadata()

    # -- metadata ------------------------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Messages stored on disk."""
        return sum(t.count for t in self.topics)

    @property
    def topic_counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self.topics}

    def _metadata(self) -> dict[str, Any]:
        files = [f for f in self._files if f.count or f is self._files[0]]
        return bag_metadata(
            self.storage,
            [TopicEntry(t.name, t.msgtype, t.serialization_format, t.offered_qos_profiles, t.rihs01, t.count)
             for t in self.topics],
            [FileEntry(f.name, f.start_ns, f.end_ns, f.count) for f in files],
            ros_distro=self.ros_distro,
        )  # fmt: skip

    def _write_metadata(self) -> None:
        write_metadata(self.path, self._metadata())

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
