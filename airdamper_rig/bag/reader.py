"""Opening bags (any rosbag2 bag rosbags reads: mcap or sqlite3, ours or ``ros2 bag record``'s) with clear
errors, and ``airdamper bag info``'s summary."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader

from airdamper_rig.bag.errors import BagError

EXPECTED = "a rosbag2 bag directory (metadata.yaml + .mcap or .db3 files, e.g. from `airdamper bag record`)"


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.rstrip(".")


@contextlib.contextmanager
def open_bag(path: Path | str) -> Iterator[Reader]:
    """An open rosbags Reader; BagError naming the problem when ``path`` is not a readable bag."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist; expected {EXPECTED}")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a bag: it has no metadata.yaml; expected {EXPECTED}")
    if path.is_file() and path.suffix not in {".mcap", ".db3"}:
        raise BagError(f"{path} is not a bag (suffix {path.suffix!r}); expected {EXPECTED}")
    reader = Reader(path)
    try:
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, sqlite/apsw, yaml and OS errors here
        raise BagError(f"cannot open bag {path}: {_reason(exc)}") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def messages(
    reader: Reader, connections: Sequence[Connection] = ()
) -> Iterator[tuple[Connection, int, bytes]]:
    """reader.messages() with storage errors (truncated or corrupt files) turned into BagError."""
    try:
        yield from reader.messages(connections=connections)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f"cannot read messages of bag {reader.path}: {_reason(exc)}") from None


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int
    rate_hz: float  # count / bag duration
    serialization_format: str
    reliability: str  # of the first offered QoS profile, '' if none recorded
    durability: str


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    files: tuple[str, ...]
    size_bytes: int
    start_ns: int
    duration_s: float
    message_count: int
    topics: tuple[TopicSummary, ...]


def _storage_id(path: Path) -> str:
    if path.is_file():
        return {".mcap": "mcap", ".db3": "sqlite3"}[path.suffix]
    from ruamel.yaml import YAML

    meta = YAML(typ="safe").load((path / "metadata.yaml").read_text())
    return str(meta["rosbag2_bagfile_information"]["storage_identifier"])


def bag_info(path: Path | str) -> BagInfo:
    """Topics, types, counts, duration, rates and storage of a bag (from its metadata/summary)."""
    path = Path(path)
    with open_bag(path) as reader:
        duration_s = reader.duration / 1e9 if reader.message_count else 0.0
        counts: dict[str, int] = {}
        first: dict[str, Connection] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
            first.setdefault(c.topic, c)
        topics = []
        for name, c in sorted(first.items()):
            profiles = getattr(c.ext, "offered_qos_profiles", None)
            qos = profiles[0] if profiles else None
            topics.append(
                TopicSummary(
                    name=name,
                    msgtype=c.msgtype,
                    count=counts[name],
                    rate_hz=counts[name] / duration_s if duration_s > 0 else 0.0,
                    serialization_format=getattr(c.ext, "serialization_format", "cdr"),
                    reliability=qos.reliability.name.lower() if qos else "",
                    durability=qos.durability.name.lower() if qos else "",
                )
            )
        files = (
            [path] if path.is_file() else sorted(p for p in path.iterdir() if p.suffix in {".mcap", ".db3"})
        )
        return BagInfo(
            path=path,
            storage=_storage_id(path),
            files=tuple(p.name for p in files),
            size_bytes=sum(p.stat().st_size for p in files),
            start_ns=reader.start_time if reader.message_count else 0,
            duration_s=duration_s,
            message_count=reader.message_count,
            topics=tuple(topics),
        )


def format_info(info: BagInfo) -> str:
    """The human summary printed by ``airdamper bag info``."""
    lines = [
        f"Bag:        {info.path}",
        f"Storage:    {info.storage} ({len(info.files)} file(s), {info.size_bytes / 1e6:.3f} MB)",
        f"Files:      {', '.join(info.files)}",
        f"Duration:   {info.duration_s:.3f} s",
        f"Start:      {info.start_ns / 1e9:.9f} s",
        f"Messages:   {info.message_count}",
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
