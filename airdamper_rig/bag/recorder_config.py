"""What the ``bag_recorder`` node records, where, and how often it drains and flushes (its parameters)."""

from __future__ import annotations

from dataclasses import dataclass

from airdamper_rig.bag.writer import STORAGES
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class RecorderConfig:
    """One recording: the bag, what goes in, and the node's wall-clock periods [s]."""

    output: str = ""  # bag directory to create ("" = rosbag2_<date>)
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    storage: str = "mcap"
    max_bag_size_bytes: int = 0
    max_bag_duration_s: float = 0.0
    flush_period_s: float = 0.5
    discovery_period_s: float = 0.5
    drain_period_s: float = 0.02
    queue_depth: int = 2000

    def records_something(self) -> bool:
        """False when neither topics nor all_topics say what to record."""
        return bool(self.topics) or self.all_topics

    def __post_init__(self) -> None:
        object.__setattr__(self, "topics", tuple(self.topics))
        if self.storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {self.storage!r}")


RECORDER_PARAMETERS = ParameterTable(
    [
        ParameterSpec("output", "bag directory to create (default rosbag2_<date>)", read_only=True),
        ParameterSpec("topics", "topics to record (empty + all_topics = every topic)", read_only=True),
        ParameterSpec("all_topics", "record every topic in the graph", read_only=True),
        ParameterSpec("storage", "storage plugin: mcap | sqlite3", read_only=True),
        ParameterSpec(
            "max_bag_size_bytes",
            "split the bag at this file size [bytes], 0 = no split",
            0,
            2**62,
            read_only=True,
        ),
        ParameterSpec(
            "max_bag_duration_s", "split the bag at this duration [s], 0 = no split", 0.0, 1e9, read_only=True
        ),
        ParameterSpec(
            "flush_period_s",
            "wall-clock period of making the bag readable on disk [s]",
            0.05,
            10.0,
            read_only=True,
        ),
        ParameterSpec(
            "discovery_period_s",
            "wall-clock period of looking for new topics [s]",
            0.05,
            10.0,
            read_only=True,
        ),
        ParameterSpec(
            "drain_period_s",
            "wall-clock period of taking the queued messages of every subscription [s]",
            0.001,
            1.0,
            read_only=True,
        ),
        ParameterSpec("queue_depth", "subscription queue depth [messages]", 1, 1_000_000, read_only=True),
    ]
)
