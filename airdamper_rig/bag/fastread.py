"""Bulk reading of chosen topics from MCAP files without a Python step per message.

Each MCAP chunk is followed by message index records: (log time, offset) of every message of a channel in
that chunk. With those, a chunk's messages of a topic are a set of offsets into the decompressed chunk, so
their record lengths, timestamps and payload bytes come out as numpy arrays (equal-length payloads as an
(n, L) byte matrix, which :func:`airdamper_rig.cdr.decode_joint_state_rows` decodes in one go).
Anything else (no message indexes, sqlite3 storage) returns None: callers then use the generic reader.
"""

from __future__ import annotations

import struct
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from rosbags.rosbag2.storage_mcap import decompress

MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Payloads:
    """One topic's messages: arrival times [ns] and payloads grouped by length (file order)."""

    bag_ns: list[np.ndarray] = field(default_factory=list)
    groups: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (positions, (n, L) rows)
    count: int = 0

    def add(self, ns: np.ndarray, rows_by_length: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self.bag_ns.append(ns)
        for local, rows in rows_by_length:
            self.groups.append((local + self.count, rows))
        self.count += ns.size


class NotIndexedError(Exception):
    """The file lacks what the fast path needs; use the generic reader."""


def _u64(buf: bytes | memoryview, pos: int) -> int:
    return int(struct.unpack_from("<Q", buf, pos)[0])


def _chunk_records(data: bytes) -> tuple[bytes, int]:
    """(decompressed records, offset of the records) of one chunk record body."""
    _start, _end, size, crc = struct.unpack_from("<QQQI", data, 0)
    (n,) = struct.unpack_from("<I", data, 28)
    compression = data[32 : 32 + n].decode()
    pos = 32 + n
    length = _u64(data, pos)
    raw = data[pos + 8 : pos + 8 + length]
    return (raw if not compression else decompress(raw, compression, size, crc)), 0


def _message_index(body: bytes) -> tuple[int, np.ndarray]:
    (channel,) = struct.unpack_from("<H", body, 0)
    (nbytes,) = struct.unpack_from("<I", body, 2)
    pairs = np.frombuffer(body, dtype="<u8", count=nbytes // 8, offset=6).reshape(-1, 2)
    return channel, pairs


def _rows(chunk: np.ndarray, offsets: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Payload byte matrices of the message records at ``offsets``, grouped by payload length."""
    offsets = offsets.astype(np.int64)
    lens = np.ascontiguousarray(sliding_window_view(chunk, 8)[offsets + 1]).view("<u8").ravel() - 22
    out = []
    for size in np.unique(lens):
        local = np.flatnonzero(lens == size)
        out.append((local, sliding_window_view(chunk, int(size))[offsets[local] + 31]))
    return out


def read_mcap_topics(path: Path, channels: dict[int, str], topics: Collection[str]) -> dict[str, Payloads]:
    """Payloads of ``topics`` in one MCAP file; ``channels`` maps its channel ids to topic names."""
    wanted = {cid for cid, name in channels.items() if name in topics}
    out = {t: Payloads() for t in topics}
    data = path.read_bytes()
    if data[:8] != MAGIC:
        raise NotIndexedError("not an MCAP file")
    pos = 8
    chunk: np.ndarray | None = None
    indexed_chunks = chunks = 0
    end = len(data)
    while pos + 9 <= end:
        op = data[pos]
        length = _u64(data, pos + 1)
        body_start, pos = pos + 9, pos + 9 + length
        if pos > end:
            break  # a torn last record (killed writer): what came before is complete
        if op == 0x06:
            records, _ = _chunk_records(data[body_start:pos])
            chunk = np.frombuffer(records, dtype=np.uint8)
            chunks += 1
        elif op == 0x07 and chunk is not None:
            channel, pairs = _message_index(data[body_start:pos])
            indexed_chunks += 1
            if channel in wanted and pairs.size:
                order = np.argsort(pairs[:, 0], kind="stable")
                pairs = pairs[order]
                out[channels[channel]].add(pairs[:, 0].astype(np.int64), _rows(chunk, pairs[:, 1]))
        elif op == 0x05:
            raise NotIndexedError("messages outside chunks")
        elif op in (0x0F, 0x02):  # data end, footer
            break
    if chunks and not indexed_chunks:
        raise NotIndexedError("chunks without message indexes")
    return out
