"""MCAP records as rosbag2's mcap storage plugin (Jazzy) writes them, built in bulk, and an append-only
MCAP file that ends in a valid footer after every append.

Record layouts follow the MCAP specification (little endian; opcode u8, record length u64, body).
Messages are written in batches: one chunk per batch, its 31-byte message headers built as one numpy array,
followed by one message index per channel (so readers need no scan), then the footer.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from backports import zstd as zstd  # Python 3.14's compression.zstd, backported

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
FOOTER_LEN = 9 + 20 + 8
MESSAGE_HEADER = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)  # packed: 31 bytes, the fixed part of a Message record


def record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def string(text: str | bytes) -> bytes:
    raw = text.encode() if isinstance(text, str) else text
    return struct.pack("<I", len(raw)) + raw


def string_map(items: dict[str, str]) -> bytes:
    body = b"".join(string(k) + string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def footer(summary_start: int = 0, summary_offset_start: int = 0) -> bytes:
    return record(OP_FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, 0)) + MAGIC


NO_SUMMARY_FOOTER = footer()  # summary offset 0: readers scan the data section


def header(library: str) -> bytes:
    return MAGIC + record(OP_HEADER, string("ros2") + string(library))


def schema(schema_id: int, name: str, encoding: str, data: str) -> bytes:
    return record(OP_SCHEMA, struct.pack("<H", schema_id) + string(name) + string(encoding) + string(data))


def channel(channel_id: int, schema_id: int, topic: str, encoding: str, metadata: dict[str, str]) -> bytes:
    body = struct.pack("<HH", channel_id, schema_id) + string(topic) + string(encoding) + string_map(metadata)
    return record(OP_CHANNEL, body)


def metadata_record(name: str, items: dict[str, str]) -> bytes:
    return record(OP_METADATA, string(name) + string_map(items))


@dataclass
class Batch:
    """Messages in time order: channel ids, log times [ns] (non-decreasing) and CDR payloads; publish
    times and sequence numbers default to the log time and 0 (what a recorder knows)."""

    channels: np.ndarray  # uint16
    stamps_ns: np.ndarray  # int64
    payloads: list[bytes]
    publish_ns: np.ndarray | None = None
    sequence: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.payloads)

    def __getitem__(self, part: slice) -> Batch:
        pub = None if self.publish_ns is None else self.publish_ns[part]
        seq = None if self.sequence is None else self.sequence[part]
        return Batch(self.channels[part], self.stamps_ns[part], self.payloads[part], pub, seq)


def message_records(batch: Batch) -> tuple[bytes, np.ndarray]:
    """(the Message records of a batch concatenated, the offset of each record in that byte string)."""
    n = len(batch)
    lengths = np.fromiter(map(len, batch.payloads), dtype=np.int64, count=n)
    heads = np.empty(n, MESSAGE_HEADER)
    heads["op"] = OP_MESSAGE
    heads["len"] = lengths + 22
    heads["channel"] = batch.channels
    heads["seq"] = 0 if batch.sequence is None else batch.sequence
    heads["log"] = batch.stamps_ns
    heads["pub"] = batch.stamps_ns if batch.publish_ns is None else batch.publish_ns
    view = memoryview(heads.tobytes())
    parts: list[bytes | memoryview] = [b""] * (2 * n)
    parts[0::2] = [view[i : i + 31] for i in range(0, 31 * n, 31)]
    parts[1::2] = batch.payloads
    offsets = np.zeros(n, dtype=np.int64)
    np.cumsum(lengths[:-1] + 31, out=offsets[1:])
    return b"".join(parts), offsets


@dataclass
class ChunkInfo:
    """What the summary's Chunk Index and Statistics need about one written chunk."""

    start_ns: int
    end_ns: int
    offset: int  # of the chunk record in the file
    length: int  # of the chunk record
    index_offsets: dict[int, int]  # channel -> offset of its message index record
    index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    counts: dict[int, int] = field(default_factory=dict)  # channel -> messages

    def index_record(self) -> bytes:
        offsets = b"".join(struct.pack("<HQ", c, o) for c, o in sorted(self.index_offsets.items()))
        body = struct.pack("<QQQQ", self.start_ns, self.end_ns, self.offset, self.length)
        body += struct.pack("<I", len(offsets)) + offsets + struct.pack("<Q", self.index_length)
        body += string(self.compression) + struct.pack("<QQ", self.compressed_size, self.uncompressed_size)
        return record(OP_CHUNK_INDEX, body)


def compress(data: bytes, compression: str, level: int = 3) -> bytes:
    if compression == "zstd":
        return bytes(zstd.compress(data, level=level))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.compress(data))
    if compression:
        raise ValueError(f"unsupported MCAP chunk compression {compression!r} (zstd, lz4 or none)")
    return data


def chunk_with_indexes(
    batch: Batch, file_offset: int, compression: str = "", level: int = 3
) -> tuple[bytes, ChunkInfo]:
    """One Chunk record holding the batch, then one Message Index record per channel."""
    records, offsets = message_records(batch)
    payload = compress(records, compression, level)
    start, end = int(batch.stamps_ns[0]), int(batch.stamps_ns[-1])
    body = struct.pack("<QQQI", start, end, len(records), 0) + string(compression)
    chunk = record(OP_CHUNK, body + struct.pack("<Q", len(payload)) + payload)
    info = ChunkInfo(start, end, file_offset, len(chunk), {}, 0, compression, len(payload), len(records))
    indexes = []
    pos = file_offset + len(chunk)
    for cid in np.unique(batch.channels).tolist():
        where = np.flatnonzero(batch.channels == cid)
        pairs = np.empty((where.size, 2), dtype="<u8")
        pairs[:, 0] = batch.stamps_ns[where]
        pairs[:, 1] = offsets[where]
        index = record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, pairs.nbytes) + pairs.tobytes())
        info.index_offsets[cid] = pos
        info.counts[cid] = int(where.size)
        pos += len(index)
        indexes.append(index)
    info.index_length = pos - file_offset - len(chunk)
    return chunk + b"".join(indexes), info


def statistics(chunks: Sequence[ChunkInfo], n_schemas: int, n_channels: int, n_metadata: int) -> bytes:
    counts: dict[int, int] = {}
    for c in chunks:
        for cid, n in c.counts.items():
            counts[cid] = counts.get(cid, 0) + n
    total = sum(counts.values())
    start = min((c.start_ns for c in chunks), default=0)
    end = max((c.end_ns for c in chunks), default=0)
    body = struct.pack("<QHIIII", total, n_schemas, n_channels, 0, n_metadata, len(chunks))
    body += struct.pack("<QQ", start, end)
    entries = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(counts.items()))
    return record(OP_STATISTICS, body + struct.pack("<I", len(entries)) + entries)


def summary(
    data_end: int,
    schemas: Iterable[bytes],
    channels: Iterable[bytes],
    chunks: Sequence[ChunkInfo],
    metadata: Sequence[tuple[int, int, str]],
) -> bytes:
    """Data End, the summary section (schemas, channels, chunk indexes, metadata indexes, statistics),
    the summary offsets and the footer, for a file whose data section ends at ``data_end``."""
    out = bytearray(record(OP_DATA_END, struct.pack("<I", 0)))
    summary_start = data_end + len(out)
    groups: list[tuple[int, int, int]] = []

    def group(op: int, records: Iterable[bytes]) -> None:
        start = data_end + len(out)
        blob = b"".join(records)
        if blob:
            groups.append((op, start, len(blob)))
            out.extend(blob)

    schemas, channels = list(schemas), list(channels)
    group(OP_SCHEMA, schemas)
    group(OP_CHANNEL, channels)
    group(OP_CHUNK_INDEX, [c.index_record() for c in chunks])
    group(
        OP_METADATA_INDEX,
        [record(OP_METADATA_INDEX, struct.pack("<QQ", o, n) + string(name)) for o, n, name in metadata],
    )
    group(OP_STATISTICS, [statistics(chunks, len(schemas), len(channels), len(metadata))])
    offsets_start = data_end + len(out)
    for op, start, length in groups:
        out.extend(record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length)))
    out.extend(footer(summary_start, offsets_start))
    return bytes(out)


class DiskFullError(OSError):
    """A write that did not fit; the file was put back to its state before the write."""


def pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, offset)
        if n <= 0:
            raise DiskFullError(28, "No space left on device")
        view, offset = view[n:], offset + n


class McapAppender:
    """An MCAP file that ends in a footer (summary offset 0: readers scan) after every :meth:`append`.

    Each append writes its records and a fresh footer over the old footer in one ``pwrite``. If that
    fails (disk full, quota), the footer is written back at the old end over bytes the old footer already
    occupied (no new space needed) and the file is cut there: the file is as before the append.
    """

    def __init__(self, path: os.PathLike[str] | str, library: str) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.end = 0
        try:
            pwrite_all(self.fd, header(library) + NO_SUMMARY_FOOTER, 0)
        except OSError:
            os.close(self.fd)
            raise
        self.end = len(header(library))

    def append(self, data: bytes) -> int:
        """Append records; returns their file offset."""
        offset = self.end
        try:
            pwrite_all(self.fd, data + NO_SUMMARY_FOOTER, offset)
        except OSError as exc:
            self._restore(offset)
            raise DiskFullError(exc.errno or 28, exc.strerror or "No space left on device") from None
        self.end = offset + len(data)
        return offset

    def _restore(self, end: int) -> None:
        try:
            os.pwrite(self.fd, NO_SUMMARY_FOOTER, end)
            os.ftruncate(self.fd, end + FOOTER_LEN)
        except OSError:
            pass  # cannot happen short of an I/O error: the old footer's blocks are reused

    def finish(self, tail: bytes) -> None:
        """Replace the footer by ``tail`` (Data End + summary + footer) and close the file."""
        try:
            pwrite_all(self.fd, tail, self.end)
            os.ftruncate(self.fd, self.end + len(tail))
        except OSError:
            self._restore(self.end)  # the summary did not fit: the footer-only file stays readable
            raise DiskFullError(28, "No space left on device") from None
        finally:
            os.close(self.fd)
        self.fd = -1

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
