"""LVDT calibration: ADC counts -> displacement [m]."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LvdtCalibration:
    """x [m] = meters_per_count * counts + offset_m."""

    meters_per_count: float = 50e-3 / 4096
    offset_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.meters_per_count) and self.meters_per_count > 0):
            raise ValueError(f"meters_per_count must be finite and > 0, got {self.meters_per_count}")
        if not math.isfinite(self.offset_m):
            raise ValueError(f"offset_m must be finite, got {self.offset_m}")

    def to_meters(self, counts: int) -> float:
        return self.meters_per_count * counts + self.offset_m
