"""Board calibrations (ADC counts -> SI) and the parameters that carry them: the LVDT channel an LVDT node
publishes (counts -> displacement [m]) and the pressure transducer (counts -> pressure [Pa abs])."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC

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

    def to_meters(self, counts: float) -> float:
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


TRANSDUCER_SPAN_PA_PER_V = 250000.0  # 0.5-4.5 V for 0-10 bar abs (firmware/pressure.c, docs/firmware.md)
TRANSDUCER_ZERO_V = 0.5
ADC_VOLTS_PER_COUNT = 5.0 / 4096.0  # 12-bit ADC, AVcc = 5 V reference
PRESSURE_COUNTS_MAX = 4095


@dataclass(frozen=True)
class PressureCalibration:
    """p [Pa abs] = pa_per_count * counts - zero_pa (counts: the pressure board's raw 12-bit ADC value).

    The defaults are the datasheet transfer of the 0.5-4.5 V, 0-10 bar abs transducer on a 5 V ADC:
    305.18 Pa per count, 0 Pa abs at 0.5 V (409.6 counts)."""

    pa_per_count: float = ADC_VOLTS_PER_COUNT * TRANSDUCER_SPAN_PA_PER_V
    zero_pa: float = TRANSDUCER_ZERO_V * TRANSDUCER_SPAN_PA_PER_V

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pa_per_count) and self.pa_per_count > 0):
            raise ValueError(f"pa_per_count must be finite and > 0, got {self.pa_per_count}")
        if not math.isfinite(self.zero_pa):
            raise ValueError(f"zero_pa must be finite, got {self.zero_pa}")

    def to_pa(self, counts: float) -> float:
        return self.pa_per_count * counts - self.zero_pa

    def to_counts(self, pressure_pa: float) -> int:
        """The ADC count a transducer with this transfer gives at ``pressure_pa`` (rounded, clamped to
        0..4095; 0 for a non-finite pressure)."""
        if not math.isfinite(pressure_pa):
            return 0
        return min(PRESSURE_COUNTS_MAX, max(0, round((pressure_pa + self.zero_pa) / self.pa_per_count)))


PRESSURE_CALIBRATION_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "pa_per_count",
            "transducer gain [Pa per ADC count] (p = pa_per_count * counts - zero_pa)",
            1e-3,
            1e5,
            read_only=True,
        ),
        ParameterSpec(
            "zero_pa",
            "transducer zero [Pa]: pa_per_count times the count at 0 Pa abs",
            -1e7,
            1e7,
            read_only=True,
        ),
    ]
)
"""pressure_controller's transducer calibration (read-only: `airdamper calibrate pressure` writes them)."""


DEFAULT_CALIBRATION_MAX_AGE_DAYS = 365.0
SECONDS_PER_DAY = 86400.0


@dataclass(frozen=True)
class CalibrationRecord:
    """Which calibration a node runs on: when it was made (UTC, ISO 8601; '' = the datasheet defaults), the
    board (its IDN: kind,name,firmware) and the port it was made with; older than ``max_age_days`` is
    stale. `airdamper calibrate` writes the first three with the fit."""

    date: str = ""
    board: str = ""
    port: str = ""
    max_age_days: float = DEFAULT_CALIBRATION_MAX_AGE_DAYS

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_age_days) and self.max_age_days > 0):
            raise ValueError(f"calibration_max_age_days must be finite and > 0, got {self.max_age_days}")

    def problem(self, board_idn: str, port: str, now_s: float) -> str:
        """Why the calibration should not be trusted (WARN on /diagnostics), '' when it can be (or when
        there is none: the defaults are no claim). ``board_idn`` '' while the board has not answered."""
        if not self.date:
            return ""
        made_s = parse_utc(self.date)
        if made_s is None:
            return f"calibration date {self.date!r} is not a UTC ISO 8601 time"
        age_days = (now_s - made_s) / SECONDS_PER_DAY
        if age_days > self.max_age_days:
            return (
                f"calibration of {self.date[:10]} is {age_days:.0f} days old (more than "
                f"calibration_max_age_days = {self.max_age_days:g}): calibrate again"
            )
        if self.board and board_idn and board_idn != self.board:
            return f"calibration made for board {self.board}, this port has {board_idn}: calibrate this board"
        if self.port and port != self.port:
            return f"calibration made on {self.port}, the node runs on {port}: the right board?"
        return ""


def parse_utc(text: str) -> float | None:
    """Seconds since the epoch of ``YYYY-MM-DDTHH:MM:SSZ`` (or with +00:00), None when unreadable."""
    from datetime import datetime

    try:
        moment = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


CALIBRATION_RECORD_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "calibration.date",
            "when the calibration in effect was made (UTC, ISO 8601; '' = the datasheet defaults)",
            read_only=True,
            fields=("date",),
        ),
        ParameterSpec(
            "calibration.board",
            "IDN (kind,name,firmware) of the board the calibration was made with",
            read_only=True,
            fields=("board",),
        ),
        ParameterSpec(
            "calibration.port", "port the calibration was made on", read_only=True, fields=("port",)
        ),
        ParameterSpec(
            "calibration_max_age_days",
            "a calibration older than this is a WARN on /diagnostics [days]",
            0.01,
            36500.0,
            read_only=True,
            fields=("max_age_days",),
        ),
    ]
)
"""The calibration record a calibrated node declares (lvdt_publisher, pressure_controller)."""
