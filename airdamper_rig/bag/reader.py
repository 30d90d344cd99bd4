"""Opening bags (any rosbag2 bag: mcap or sqlite3, ours or ``ros2 bag record``'s, file- or message-
compressed) with clear one-line errors, and ``airdamper bag info``'s summary.

The storage files are the truth, not metadata.yaml: topics, types, QoS, counts and times come from the
storage (rosbags' storage readers), topics are matched by name whatever QoS the metadata states, and a
metadata.yaml whose counts disagree gives a warning (``airdamper bag reindex`` rewrites it).
"""

from __future__ import annotations

import contextlib
import heapq
import shutil
import struct
import tempfile
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.mcap import zstd
from airdamper_rig.contract import NS_PER_S

EXPECTED = "a rosbag2 bag directory (metadata.yaml + .mcap or .db3 files, e.g. from `airdamper bag record`)"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
COMPRESSED_SUFFIX = ".zstd"


def one_line(exc: BaseException | str) -> str:
    """An exception's text on one line (YAML and sqlite errors span several)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.rstrip(".")


def rosbag2_ext(connection: Connection) -> ConnectionExtRosbag2:
    """The rosbag2 part of a connection (rosbags types ``ext`` as rosbag1 or rosbag2)."""
    return cast(ConnectionExtRosbag2, connection.ext)


def storage_kind(name: str) -> str | None:
    """'mcap' / 'sqlite3' for a storage file name (``x.mcap``, ``x.db3``, ``x.db3.zstd``), else None."""
    stem = name.removesuffix(COMPRESSED_SUFFIX)
    return STORAGE_SUFFIXES.get(Path(stem).suffix)


def storage_files(directory: Path) -> list[Path]:
    """The storage files in a bag directory, in name order."""
    return sorted(p for p in directory.iterdir() if p.is_file() and storage_kind(p.name))


def load_metadata(path: Path) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of ``path``/metadata.yaml; BagError (one line) when it is not one."""
    from ruamel.yaml import YAML

    where = path / "metadata.yaml"
    try:
        data = YAML(typ="safe").load(where.read_text())
    except Exception as exc:  # YAML errors, undecodable bytes, OS errors
        raise BagError(f"cannot open bag {path}: {where.name} is not valid YAML ({one_line(exc)})") from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict) or not isinstance(info.get("relative_file_paths"), list):
        raise BagError(
            f"cannot open bag {path}: {where.name} lacks rosbag2_bagfile_information.relative_file_paths "
            "(not rosbag2 metadata; `airdamper bag reindex` rebuilds it from the storage files)"
        )
    return info


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int
    rate_hz: float  # count / bag duration
    serialization_format: str
    reliability: str  # of the first offered QoS profile, '' if none recorded
    durability: str


class Bag:
    """An open bag: its storage files read directly, one connection per topic, counts from the storage."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.metadata: dict[str, Any] | None = None
        self.warnings: list[str] = []
        self._stack = contextlib.ExitStack()
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(f"bag {path} does not exist; expected {EXPECTED}")
        if path.is_file():
            if not storage_kind(path.name):
                raise BagError(f"{path} is not a bag (suffix {path.suffix!r}); expected {EXPECTED}")
            self.files = [path]
            compressed = path.name.endswith(COMPRESSED_SUFFIX)
            self.compression_format, self.compression_mode = ("zstd", "file") if compressed else ("", "")
        else:
            if not (path / "metadata.yaml").is_file():
                hint = (
                    " (it has storage files: `airdamper bag reindex` rebuilds it)"
                    if storage_files(path)
                    else ""
                )
                raise BagError(f"{path} is not a bag: it has no metadata.yaml{hint}; expected {EXPECTED}")
            self.metadata = load_metadata(path)
            self.files = [path / Path(str(p)).name for p in self.metadata["relative_file_paths"]]
            missing = [p.name for p in self.files if not p.is_file()]
            if missing:
                raise BagError(f"cannot open bag {path}: storage files missing: {', '.join(missing)}")
            self.compression_format = str(self.metadata.get("compression_format") or "")
            self.compression_mode = str(self.metadata.get("compression_mode") or "").lower()
        if self.compression_mode and self.compression_format != "zstd":
            raise BagError(
                f"cannot open bag {path}: compression {self.compression_format!r} is not supported"
            )
        self.storage = storage_kind(self.files[0].name) if self.files else ""
        self.storages = [self._open_storage(p) for p in self.files]
        self._merge_topics()
        self._check_metadata()

    def _open_storage(self, path: Path) -> McapReader | Sqlite3Reader:
        local = path
        if self.compression_mode == "file" or path.name.endswith(COMPRESSED_SUFFIX):
            local = self._decompressed(path)
        kind = storage_kind(local.name)
        reader = McapReader(local) if kind == "mcap" else Sqlite3Reader(local)
        try:
            reader.open()
        except Exception as exc:
            hint = "; `airdamper bag reindex` recovers an unfinished file" if kind == "mcap" else ""
            raise BagError(f"cannot open bag {self.path}: {path.name}: {one_line(exc)}{hint}") from None
        self._stack.callback(reader.close)
        return reader

    def _decompressed(self, path: Path) -> Path:
        tmp = Path(self._stack.enter_context(tempfile.TemporaryDirectory(prefix="airdamper_bag_")))
        out = tmp / path.name.removesuffix(COMPRESSED_SUFFIX)
        try:
            with path.open("rb") as src, zstd.open(src, "rb") as unzipped, out.open("wb") as dst:
                shutil.copyfileobj(unzipped, dst)
        except Exception as exc:
            raise BagError(
                f"cannot open bag {self.path}: {path.name} is not zstd data ({one_line(exc)})"
            ) from None
        return out

    def _merge_topics(self) -> None:
        self.connections: dict[str, Connection] = {}
        for storage in self.storages:
            for c in storage.connections:
                if not c.digest and isinstance(storage, McapReader):
                    c = c._replace(digest=_channel_metadata(storage, c.id).get("topic_type_hash", ""))
                known = self.connections.get(c.topic)
                if known is None:
                    self.connections[c.topic] = c._replace(owner=self)
                elif known.msgtype != c.msgtype:
                    self.warnings.append(
                        f"{c.topic} has types {known.msgtype} and {c.msgtype}; reading the first"
                    )
                else:
                    self.connections[c.topic] = known._replace(msgcount=known.msgcount + c.msgcount)
        meta_topics = self._metadata_topics()
        for name, (_, qos) in meta_topics.items():
            known = self.connections.get(name)
            if known is not None and not rosbag2_ext(known).offered_qos_profiles and qos:
                ext = rosbag2_ext(known)._replace(offered_qos_profiles=qos)
                self.connections[name] = known._replace(ext=ext)
        present = [s for s in self.storages if s.metadata.message_count]
        self.message_count = sum(s.metadata.message_count for s in self.storages)
        self.start_ns = min((s.metadata.start_time for s in present), default=0)
        self.end_ns = max((s.metadata.end_time - 1 for s in present), default=0)

    def _metadata_topics(self) -> dict[str, tuple[str, list[Any]]]:
        if self.metadata is None:
            return {}
        from rosbags.rosbag2.metadata import parse_qos

        out = {}
        for entry in self.metadata.get("topics_with_message_count") or []:
            with contextlib.suppress(Exception):
                meta = entry["topic_metadata"]
                out[meta["name"]] = (meta["type"], parse_qos(meta.get("offered_qos_profiles", [])))
        return out

    def _check_metadata(self) -> None:
        if self.metadata is None:
            return
        stated = self.metadata.get("message_count")
        per_topic = {}
        for entry in self.metadata.get("topics_with_message_count") or []:
            with contextlib.suppress(Exception):
                per_topic[entry["topic_metadata"]["name"]] = int(entry["message_count"])
        differ = sorted(t for t, c in self.connections.items() if per_topic.get(t, c.msgcount) != c.msgcount)
        if stated != self.message_count or differ:
            self.warnings.append(
                f"metadata.yaml counts {stated} messages, the storage files hold {self.message_count}"
                + (f" (differ: {', '.join(differ)})" if differ else "")
                + "; reading the storage (`airdamper bag reindex` rewrites metadata.yaml)"
            )

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns if self.message_count else 0

    def messages(self, topics: Collection[str] | None = None) -> Iterator[tuple[Connection, int, bytes]]:
        """Every stored message of ``topics`` (all when None) as (connection, time [ns], CDR bytes), in
        time order; storage errors (truncated or corrupt files) become BagError."""
        wanted = set(self.connections) if topics is None else set(topics)
        sources = [self._storage_messages(s, wanted) for s in self.storages]
        merged = sources[0] if len(sources) == 1 else heapq.merge(*sources, key=lambda m: m[1])
        decompress = self.compression_mode == "message"
        try:
            for connection, timestamp, data in merged:
                yield connection, timestamp, zstd.decompress(data) if decompress else data
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"cannot read messages of bag {self.path}: {one_line(exc)}") from None

    def _storage_messages(self, storage: Any, wanted: set[str]) -> Iterator[tuple[Connection, int, bytes]]:
        conns = [c for c in storage.connections if c.topic in wanted and c.topic in self.connections]
        if not conns:
            return
        ours = {
            c.id: self.connections[c.topic] for c in conns if c.msgtype == self.connections[c.topic].msgtype
        }
        for c, timestamp, data in storage.messages([c for c in conns if c.id in ours]):
            yield ours[c.id], timestamp, data

    def topic_summaries(self) -> list[TopicSummary]:
        duration_s = self.duration_ns / 1e9
        out = []
        for name, c in sorted(self.connections.items()):
            profiles = rosbag2_ext(c).offered_qos_profiles
            qos = profiles[0] if profiles else None
            out.append(
                TopicSummary(
                    name=name,
                    msgtype=c.msgtype,
                    count=c.msgcount,
                    rate_hz=c.msgcount / duration_s if duration_s > 0 else 0.0,
                    serialization_format=rosbag2_ext(c).serialization_format,
                    reliability=qos.reliability.name.lower() if qos else "",
                    durability=qos.durability.name.lower() if qos else "",
                )
            )
        return out

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def open_bag(path: Path | str) -> Iterator[Bag]:
    """An open :class:`Bag`; BagError naming the problem when ``path`` is not a readable bag."""
    bag = Bag(path)
    try:
        yield bag
    finally:
        bag.close()


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    files: tuple[str, ...]
    size_bytes: int
    compression: str  # '' or e.g. 'zstd (file)'
    start_ns: int
    duration_ns: int
    message_count: int
    topics: tuple[TopicSummary, ...]
    warnings: tuple[str, ...]

    @property
    def duration_s(self) -> float:
        return self.duration_ns / 1e9


def _channel_metadata(storage: McapReader, channel_id: int) -> dict[str, str]:
    """An MCAP channel's metadata map (rosbag2: offered_qos_profiles, topic_type_hash)."""
    raw = storage.channels[channel_id].metadata if channel_id in storage.channels else b""
    out, pos = {}, 0
    with contextlib.suppress(struct.error, UnicodeDecodeError):
        while pos < len(raw):
            (n,) = struct.unpack_from("<I", raw, pos)
            key = raw[pos + 4 : pos + 4 + n].decode()
            pos += 4 + n
            (m,) = struct.unpack_from("<I", raw, pos)
            out[key] = raw[pos + 4 : pos + 4 + m].decode()
            pos += 4 + m
    return out


def _chunk_compressions(bag: Bag) -> set[str]:
    out: set[str] = set()
    for s in bag.storages:
        if isinstance(s, McapReader):
            out.update(c.compression for c in s.chunks if c.compression)
    return out


def bag_info(path: Path | str) -> BagInfo:
    """Topics, types, counts, duration, rates, storage and compression of a bag (from its storage)."""
    with open_bag(path) as bag:
        compression = f"{bag.compression_format} ({bag.compression_mode})" if bag.compression_mode else ""
        chunks = _chunk_compressions(bag)
        if chunks:
            compression = ", ".join(filter(None, [compression, f"{'/'.join(sorted(chunks))} (mcap chunks)"]))
        return BagInfo(
            path=bag.path,
            storage=bag.storage or "",
            files=tuple(p.name for p in bag.files),
            size_bytes=sum(p.stat().st_size for p in bag.files),
            compression=compression,
            start_ns=bag.start_ns,
            duration_ns=bag.duration_ns,
            message_count=bag.message_count,
            topics=tuple(bag.topic_summaries()),
            warnings=tuple(bag.warnings),
        )


def seconds_text(ns: int) -> str:
    """Exact seconds of a nanosecond count (no float rounding)."""
    sign, ns = ("-", -ns) if ns < 0 else ("", ns)
    return f"{sign}{ns // NS_PER_S}.{ns % NS_PER_S:09d}"


def format_info(info: BagInfo) -> str:
    """The human summary printed by ``airdamper bag info``."""
    lines = [
        f"Bag:          {info.path}",
        f"Storage:      {info.storage} ({len(info.files)} file(s), {info.size_bytes / 1e6:.3f} MB)",
        f"Files:        {', '.join(info.files)}",
        f"Compression:  {info.compression or 'none'}",
        f"Duration:     {seconds_text(info.duration_ns)} s",
        f"Start:        {seconds_text(info.start_ns)} s",
        f"End:          {seconds_text(info.start_ns + info.duration_ns)} s",
        f"Messages:     {info.message_count}",
        "Topics:",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    for t in info.topics:
        qos = f"{t.reliability}/{t.durability}" if t.reliability else "no QoS recorded"
        lines.append(
            f"  {t.name:<{width}}  {t.msgtype}  count={t.count}  rate={t.rate_hz:.2f} Hz  "
            f"{t.serialization_format}  {qos}"
        )
    return "\n".join(lines)
