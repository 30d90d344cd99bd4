"""The timing of ``airdamper bag play``: when (wall clock offset) each recorded message is due."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PlayOptions:
    rate: float = 1.0  # playback speed factor (2 = twice as fast)
    start_offset_s: float = 0.0  # skip this much bag time from the start
    clock_hz: float = 100.0  # /clock publication rate when --clock is on

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"--rate must be a positive number, got {self.rate}")
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0):
            raise ValueError(f"--start-offset must be >= 0 s, got {self.start_offset_s}")
        if not (math.isfinite(self.clock_hz) and self.clock_hz > 0):
            raise ValueError(f"--clock-hz must be positive, got {self.clock_hz}")


@dataclass(frozen=True)
class Due:
    wall_offset_s: float  # seconds after playback start at which to publish
    bag_time_ns: int  # the recorded timestamp (what /clock shows at that moment)
    connection: Any
    data: bytes


def schedule(
    records: Iterable[tuple[Any, int, bytes]], bag_start_ns: int, options: PlayOptions
) -> Iterator[Due]:
    """Messages from ``bag_start_ns + start_offset`` on, each due at (t - first) / rate wall seconds."""
    first_ns = bag_start_ns + int(options.start_offset_s * 1e9)
    for connection, timestamp_ns, data in records:
        if timestamp_ns < first_ns:
            continue
        yield Due((timestamp_ns - first_ns) / 1e9 / options.rate, timestamp_ns, connection, data)


def bag_time_ns(wall_offset_s: float, bag_start_ns: int, options: PlayOptions) -> int:
    """The bag time [ns] corresponding to a wall offset since playback start (for /clock)."""
    return bag_start_ns + int(options.start_offset_s * 1e9) + int(wall_offset_s * options.rate * 1e9)
