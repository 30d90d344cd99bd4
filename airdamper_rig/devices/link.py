"""The host side of one board link, without ROS: its parameters and its health (what /diagnostics says)."""

from __future__ import annotations

from dataclasses import dataclass

from airdamper_rig.contract import DiagnosticValue, Level
from airdamper_rig.devices.driver import MAX_READ_BATCH_S, DriverStats
from airdamper_rig.devices.protocol import Identify
from airdamper_rig.model.geometry import check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class BoardLinkConfig:
    """How a hardware node reaches its board (an empty ``port`` is refused by the node, naming it)."""

    port: str = ""
    autostart: bool = True
    stale_timeout_s: float = 1.0
    clock_quantile: float = 0.01
    tick_clock: bool = True
    read_batch_s: float = 0.0

    def __post_init__(self) -> None:
        check_positive("stale_timeout_s", self.stale_timeout_s)
        if not 0.0 <= self.clock_quantile < 1.0:
            raise ValueError(f"clock_quantile must be in [0, 1), got {self.clock_quantile!r}")


BOARD_LINK_PARAMETERS = ParameterTable(
    [
        ParameterSpec("port", "serial device path or pyserial URL of the board", read_only=True),
        ParameterSpec(
            "autostart", "configure and activate at start-up (else wait for ~/change_state)", read_only=True
        ),
        ParameterSpec("stale_timeout_s", "no sample for this long [s, steady clock] = stale", 0.05, 60.0),
        ParameterSpec(
            "clock_quantile",
            "quantile of (receipt - device) time per bucket used for the device clock mapping: low (0.01) "
            "for hardware latency with a sharp floor, higher (0.25) for sim time that advances in steps",
            0.0,
            0.9,
            read_only=True,
        ),
        ParameterSpec(
            "tick_clock",
            "on sim time, read each receipt's time off the /clock ticks by their source timestamps (the "
            "first tick published after it) instead of the node clock (the last tick received)",
            read_only=True,
        ),
        ParameterSpec(
            "read_batch_s",
            "mean span [s] of the frames handled as one batch (ports read from their fd): after each read "
            "the thread sleeps about this long (0.5-1.5x), then handles what came with the next fresh burst "
            "(less CPU, up to 1.5x that plus a sample period of latency); 0 handles each burst as it arrives",
            0.0,
            MAX_READ_BATCH_S,
            read_only=True,
        ),
    ]
)


RATE_WARN_FRACTION = 0.10  # a sample rate off the commanded one by more than this: WARN
RATE_ERROR_FACTOR = 2.0  # ... by more than this factor (either way): ERROR


def measured_rate_hz(stats: DriverStats, previous: DriverStats | None) -> float | None:
    """Samples per second of sample time (ROS time, so sim time counts at any real-time factor) between two
    snapshots; None when no sample time passed."""
    if previous is None or stats.last_sample_stamp_s is None or previous.last_sample_stamp_s is None:
        return None
    elapsed = stats.last_sample_stamp_s - previous.last_sample_stamp_s
    return (stats.samples - previous.samples) / elapsed if elapsed > 0.0 else None


def rate_health(rate_hz: float | None, commanded_hz: float | None) -> tuple[Level, str]:
    """How far the measured sample rate is from the one the host commanded (OK when either is unknown)."""
    if rate_hz is None or not commanded_hz:
        return Level.OK, ""
    ratio = rate_hz / commanded_hz
    text = f"sample rate {rate_hz:.4g} Hz, commanded {commanded_hz:.4g} Hz"
    if not 1.0 / RATE_ERROR_FACTOR <= ratio <= RATE_ERROR_FACTOR:
        return Level.ERROR, text
    if abs(ratio - 1.0) > RATE_WARN_FRACTION:
        return Level.WARN, text
    return Level.OK, ""


def link_health(
    stats: DriverStats, previous: DriverStats | None, stale_timeout_s: float
) -> tuple[Level, str]:
    """Level and message for a link, from the stats now and one period ago. Stale means no *sample*: a
    board that only answers keepalives is not streaming."""
    if not stats.connected:
        return Level.ERROR, f"board not connected ({stats.last_error or 'opening'}); retrying"
    if stats.seconds_since_sample > stale_timeout_s:
        if stats.seconds_since_data <= stale_timeout_s:
            return (
                Level.ERROR,
                f"stale: the board answers but sent no sample for {stats.seconds_since_sample:.1f} s",
            )
        return Level.ERROR, f"stale: no frame for {stats.seconds_since_data:.1f} s"
    rate_level, rate_text = rate_health(measured_rate_hz(stats, previous), stats.commanded_rate_hz)
    if rate_level is Level.ERROR:
        return rate_level, rate_text
    if previous is None:
        return Level.OK, "streaming"
    new_errors = stats.parse_error_count - previous.parse_error_count
    new_gaps = stats.dropped - previous.dropped
    reboots = max(stats.boots - previous.boots, stats.restarts - previous.restarts)
    if stats.unclocked > previous.unclocked and stats.samples == previous.samples:
        return Level.WARN, "no ROS time yet (use_sim_time and no /clock): frames cannot be stamped"
    if reboots > 0:
        total = max(stats.boots, stats.restarts)
        return Level.WARN, f"board restarted ({total} since start); its setup (RATE) was sent again"
    if new_errors > 0:
        return (
            Level.WARN,
            f"{new_errors} corrupt lines in the last period ({stats.last_parse_error}); discarded",
        )
    if new_gaps > 0:
        return Level.WARN, f"{new_gaps} samples lost (sequence gaps) in the last period"
    if rate_level is Level.WARN:
        return rate_level, rate_text
    if stats.last_nak and stats.last_nak != previous.last_nak:
        return Level.WARN, f"board refused a command: {stats.last_nak}"
    return Level.OK, "streaming"


def board_idn(identity: Identify) -> str:
    """kind,name,firmware of a board's IDN: what run.json and a calibration record of the board."""
    return f"{identity.board},{identity.name},{identity.firmware}"


class LinkMonitor:
    """Health of one link from periodic stats snapshots: level, message and the diagnostic key/values."""

    def __init__(self) -> None:
        self.previous: DriverStats | None = None

    def update(
        self, stats: DriverStats, stale_timeout_s: float
    ) -> tuple[Level, str, dict[str, DiagnosticValue]]:
        """Judge ``stats`` against the previous snapshot (one period ago) and remember it."""
        previous, self.previous = self.previous, stats
        level, message = link_health(stats, previous, stale_timeout_s)
        values: dict[str, DiagnosticValue] = {
            "port": stats.port,
            "connected": stats.connected,
            "rate_hz": measured_rate_hz(stats, previous) or 0.0,
            "commanded_rate_hz": stats.commanded_rate_hz or 0.0,
            "samples": stats.samples,
            "sequence_gaps": stats.dropped,
            "parse_errors": stats.parse_error_count,
            **{f"parse_errors.{k}": v for k, v in stats.parse_errors.items()},
            "reconnects": stats.reconnects,
            "restarts": stats.restarts,
            "boots": stats.boots,
            "clock_resets": stats.clock_resets,
            "unclocked": stats.unclocked,
            "seconds_since_data": round(stats.seconds_since_data, 3),
            "seconds_since_sample": round(stats.seconds_since_sample, 3),
            "last_error": stats.last_error,
            "last_nak": stats.last_nak,
            "last_fault": stats.last_fault,
            "board": stats.identity.name if stats.identity else "",
            "board_idn": board_idn(stats.identity) if stats.identity else "",
        }
        return level, message, values
