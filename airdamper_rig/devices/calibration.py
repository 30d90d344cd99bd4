"""LVDT calibration (ADC counts -> displacement [m]) and the channel an LVDT node publishes (parameters)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from airdamper_rig.contract import MAX_LVDT_RATE_HZ
from airdamper_rig.parameters import ParameterSpec, ParameterTable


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


@dataclass(frozen=True)
class LvdtChannelConfig:
    """One LVDT board's channel: output topic and JointState name, calibration, sample rate [Hz]."""

    joint_name: str = ""
    topic: str = ""
    calibration: LvdtCalibration = LvdtCalibration()
    sample_rate_hz: float = 250.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sample_rate_hz) and 0.0 < self.sample_rate_hz <= MAX_LVDT_RATE_HZ):
            raise ValueError(f"sample_rate_hz must be in (0, {MAX_LVDT_RATE_HZ}], got {self.sample_rate_hz}")


LVDT_CHANNEL_PARAMETERS = ParameterTable(
    [
        ParameterSpec("joint_name", "JointState name of this displacement", read_only=True),
        ParameterSpec("topic", "output topic (JointState)", read_only=True),
        ParameterSpec(
            "meters_per_count",
            "ADC LSB [m/count] (12 bit over +/-25 mm)",
            1e-9,
            1e-3,
            read_only=True,
            fields=("calibration.meters_per_count",),
        ),
        ParameterSpec(
            "offset_m",
            "added to the calibrated displacement [m]",
            -0.1,
            0.1,
            fields=("calibration.offset_m",),
        ),
        ParameterSpec("sample_rate_hz", "board sample rate [Hz], sent to the board", 1.0, MAX_LVDT_RATE_HZ),
    ]
)
