"""``airdamper bag reindex BAG``: make an unfinished bag whole again, as ``ros2 bag reindex`` and
``mcap recover`` do.

- An MCAP file without a summary, or cut off mid-record (a writer killed, a disk that filled up), is
  rewritten: every complete record is kept (schemas, channels, metadata, messages of intact chunks, and
  the complete messages at the start of a torn chunk, decompressed as far as the data goes), then
  chunks with message indexes, the summary and the footer are written anew (temp file + rename).
- A sqlite3 file is opened read-write once, so sqlite rolls back a hot journal left by a crash.
- metadata.yaml is rebuilt from what the storage files hold (topics, types, QoS, counts, times);
  ros_distro and custom_data of a readable old metadata.yaml are kept.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.bag import mcap
from airdamper_rig.bag.errors import BagError
from airdamper_rig.bag.metadata import ROS_DISTRO, FileEntry, TopicEntry, bag_metadata, write_metadata
from airdamper_rig.bag.reader import (
    COMPRESSED_SUFFIX,
    Bag,
    load_metadata,
    one_line,
    rosbag2_ext,
    storage_files,
    storage_kind,
)

CHUNK_BYTES = 1 << 20


def _records(buf: bytes | memoryview, pos: int = 0) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of each complete record from ``pos``; stops at the end or at a torn record."""
    view = memoryview(buf)
    end = len(view)
    while pos + 9 <= end:
        op, length = struct.unpack_from("<BQ", view, pos)
        if pos + 9 + length > end:
            return
        yield op, view[pos + 9 : pos + 9 + length]
        pos += 9 + length


def _partial_decompress(data: bytes, compression: str) -> bytes:
    """As much of a compressed chunk's records as a (possibly cut) compressed stream holds."""
    try:
        if compression == "zstd":
            return bytes(mcap.zstd.ZstdDecompressor().decompress(data))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
    except Exception:
        return b""
    return data if not compression else b""


@dataclass
class Recovered:
    """The content of an MCAP file, record by record."""

    library: str = ""
    schemas: dict[int, bytes] = field(default_factory=dict)  # id -> record
    schema_of_channel: dict[int, int] = field(default_factory=dict)
    channels: dict[int, bytes] = field(default_factory=dict)  # id -> record
    metadata: list[bytes] = field(default_factory=list)  # Metadata records other than rosbag2's
    channel_ids: list[int] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)
    publish_ns: list[int] = field(default_factory=list)
    sequence: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)
    compression: str = ""
    complete: bool = True  # False: the file was cut off or had no summary
    summary: bool = False

    def take(self, op: int, body: memoryview) -> None:
        if op == mcap.OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", body)
            self.schemas.setdefault(sid, mcap.record(op, bytes(body)))
        elif op == mcap.OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body)
            self.channels.setdefault(cid, mcap.record(op, bytes(body)))
            self.schema_of_channel.setdefault(cid, sid)
        elif op == mcap.OP_MESSAGE and len(body) >= 22:
            cid, seq, log, pub = struct.unpack_from("<HIQQ", body)
            self.channel_ids.append(cid)
            self.sequence.append(seq)
            self.log_ns.append(log)
            self.publish_ns.append(pub)
            self.payloads.append(bytes(body[22:]))
        elif op == mcap.OP_CHUNK:
            self._chunk(body)
        elif op == mcap.OP_METADATA:
            (n,) = struct.unpack_from("<I", body)
            if bytes(body[4 : 4 + n]) != b"rosbag2":
                self.metadata.append(mcap.record(op, bytes(body)))

    def _chunk(self, body: memoryview, torn: bool = False) -> None:
        if len(body) < 32:
            return
        (n,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32 : 32 + n]).decode(errors="replace")
        self.compression = self.compression or compression
        start = 32 + n + 8
        data = bytes(body[start:])
        if torn:
            records = _partial_decompress(data, compression)
        else:
            try:
                records = mcap.zstd.decompress(data) if compression == "zstd" else data
                if compression == "lz4":
                    import lz4.frame

                    records = lz4.frame.decompress(data)
            except Exception:
                records = _partial_decompress(data, compression)
        for op, inner in _records(records):
            self.take(op, inner)

    def batch(self) -> mcap.Batch:
        """All messages in log-time order (stable)."""
        order = np.argsort(np.asarray(self.log_ns, dtype=np.int64), kind="stable")
        return mcap.Batch(
            np.asarray(self.channel_ids, dtype=np.uint16)[order],
            np.asarray(self.log_ns, dtype=np.int64)[order],
            [self.payloads[i] for i in order.tolist()],
            np.asarray(self.publish_ns, dtype=np.uint64)[order],
            np.asarray(self.sequence, dtype=np.uint32)[order],
        )


def scan_mcap(data: bytes) -> Recovered:
    """Every complete record of an MCAP file, whether or not it was finished."""
    if data[:8] != mcap.MAGIC:
        raise BagError("not an MCAP file (bad magic)")
    out = Recovered(complete=False)
    pos = 8
    view = memoryview(data)
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", view, pos)
        body_end = pos + 9 + length
        if body_end > len(data):
            if op == mcap.OP_CHUNK:
                out._chunk(view[pos + 9 :], torn=True)
            break
        body = view[pos + 9 : body_end]
        if op == mcap.OP_HEADER:
            (n,) = struct.unpack_from("<I", body)
            (m,) = struct.unpack_from("<I", body, 4 + n)
            out.library = bytes(body[8 + n : 8 + n + m]).decode(errors="replace")
        elif op in (mcap.OP_DATA_END, mcap.OP_FOOTER):
            out.complete = op == mcap.OP_DATA_END
            rest = data[body_end:]
            out.summary = out.complete and len(rest) > mcap.FOOTER_LEN and rest.endswith(mcap.MAGIC)
            break
        elif op == 0 or op > 0x7F:
            break  # not a record: garbage where the file was cut
        else:
            out.take(op, body)
        pos = body_end
    return out


def write_recovered(path: Path, rec: Recovered, metadata_yaml: str) -> None:
    """A complete, indexed MCAP file with the recovered content (written next to ``path``, then renamed)."""
    tmp = path.with_name(path.name + ".reindex")
    tmp.unlink(missing_ok=True)
    out = mcap.McapAppender(tmp, rec.library or "airdamper_rig reindex")
    try:
        head = b"".join(rec.schemas[s] for s in sorted(rec.schemas))
        out.append(head + b"".join(rec.channels[c] for c in sorted(rec.channels)))
        batch = rec.batch()
        sizes = np.fromiter(map(len, batch.payloads), dtype=np.int64, count=len(batch)) + 31
        chunk_of = np.cumsum(sizes) // CHUNK_BYTES  # about CHUNK_BYTES of records per chunk
        cuts = [0, *(np.flatnonzero(np.diff(chunk_of)) + 1).tolist(), len(batch)]
        chunks = []
        for lo, hi in itertools.pairwise(cuts):
            if hi > lo:
                data, info = mcap.chunk_with_indexes(batch[lo:hi], out.end, rec.compression)
                out.append(data)
                chunks.append(info)
        meta = (
            mcap.metadata_record("rosbag2", {"serialized_metadata": metadata_yaml}) if metadata_yaml else b""
        )
        extra = b"".join(rec.metadata)
        index = [(out.end + len(extra), len(meta), "rosbag2")] if meta else []
        tail = mcap.summary(
            out.end + len(extra) + len(meta), list(rec.schemas.values()), list(rec.channels.values()), chunks,
            index,
        )  # fmt: skip
        out.finish(extra + meta + tail)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def _rollback_sqlite(path: Path) -> None:
    """Open the database read-write once: sqlite rolls a hot journal back."""
    try:
        conn = sqlite3.connect(path)
        try:
            conn.execute("SELECT count(*) FROM messages").fetchone()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise BagError(f"{path.name}: not a readable rosbag2 sqlite3 file ({one_line(exc)})") from None


def reindex(path: Path | str) -> list[str]:
    """Rebuild ``path``'s storage indexes (MCAP) and metadata.yaml; returns one report line per file."""
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"reindex needs a bag directory, {path} is not one")
    old: dict[str, Any] = {}
    if (path / "metadata.yaml").is_file():
        with contextlib.suppress(BagError):
            old = load_metadata(path)
    files = [p for p in storage_files(path) if not p.name.endswith((".tmp", ".reindex"))]
    if not files:
        raise BagError(f"{path} holds no storage files (.mcap, .db3, or those .zstd-compressed) to reindex")
    kinds = {str(storage_kind(p.name)) for p in files}
    if len(kinds) > 1:
        raise BagError(f"{path} mixes storage kinds {sorted(kinds)}; reindex one kind per bag")
    report = []
    for p in files:
        if p.name.endswith(COMPRESSED_SUFFIX):
            report.append(f"{p.name}: compressed file, read as it is")
        elif storage_kind(p.name) == "sqlite3":
            _rollback_sqlite(p)
            report.append(f"{p.name}: sqlite3, consistent")
        else:
            report.append(_reindex_mcap(p))
    info = _metadata_from_storage(path, files, old)
    write_metadata(path, info)
    report.append(
        f"metadata.yaml: {info['message_count']} messages on {len(info['topics_with_message_count'])} topics "
        f"in {len(files)} file(s)"
    )
    return report


def _reindex_mcap(p: Path) -> str:
    data = p.read_bytes()
    try:
        rec = scan_mcap(data)
    except BagError as exc:
        raise BagError(f"{p.name}: {exc}") from None
    if rec.complete and rec.summary:
        return f"{p.name}: complete, {len(rec.payloads)} messages"
    write_recovered(p, rec, "")
    state = "unfinished (no summary)" if rec.complete or data.endswith(mcap.MAGIC) else "cut off"
    return f"{p.name}: {state}, recovered {len(rec.payloads)} messages, index and summary rebuilt"


def _metadata_from_storage(path: Path, files: list[Path], old: dict[str, Any]) -> dict[str, Any]:
    compressed = all(p.name.endswith(COMPRESSED_SUFFIX) for p in files)
    topics: dict[str, TopicEntry] = {}
    entries = []
    for p in files:
        with Bag(p) as bag:
            for name, c in bag.connections.items():
                known = topics.get(name)
                count = c.msgcount + (known.message_count if known else 0)
                ext = rosbag2_ext(c)
                topics[name] = TopicEntry(
                    name, c.msgtype, ext.serialization_format, ext.offered_qos_profiles, c.digest, count
                )
            entries.append(FileEntry(p.name, bag.start_ns, bag.end_ns, bag.message_count))
    return bag_metadata(
        str(storage_kind(files[0].name)),
        list(topics.values()),
        entries,
        compression_format="zstd" if compressed else "",
        compression_mode="file" if compressed else "",
        ros_distro=str(old.get("ros_distro") or ROS_DISTRO),
        custom_data=old.get("custom_data"),
    )
