"""Cam motor supervision without ROS: a stall is a measured speed that stays far below the commanded one
(pure; time from the encoder sample stamps, SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class StallLimits:
    """Measured below ``min_speed_ratio`` x commanded for ``timeout_s`` while commanded >= ``min_command_hz``
    is a stall. The timeout covers the motor's lag behind the ramp (first order, about 0.3 s)."""

    min_speed_ratio: float = 0.5
    timeout_s: float = 2.0
    min_command_hz: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.min_speed_ratio < 1.0:
            raise ValueError(f"min_speed_ratio must be in (0, 1), got {self.min_speed_ratio!r}")
        for name in ("timeout_s", "min_command_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")


class StallMonitor:
    """Feed every encoder sample; ``stalled`` latches until :meth:`reset` (a new command)."""

    def __init__(self, limits: StallLimits) -> None:
        self.limits = limits
        self.stalled = False
        self.reason = ""
        self.stalls = 0
        self._slow_since_s: float | None = None

    def reset(self) -> None:
        self.stalled = False
        self.reason = ""
        self._slow_since_s = None

    def update(self, stamp_s: float, commanded_hz: float, measured_hz: float) -> bool:
        """Account for one sample; True exactly when a stall is detected by this sample."""
        if self.stalled:
            return False
        lim = self.limits
        slow = commanded_hz >= lim.min_command_hz and abs(measured_hz) < lim.min_speed_ratio * commanded_hz
        if not slow:
            self._slow_since_s = None
            return False
        if self._slow_since_s is None:
            self._slow_since_s = stamp_s
        if stamp_s - self._slow_since_s < lim.timeout_s:
            return False
        self.stalled = True
        self.stalls += 1
        self.reason = (
            f"cam stalled: commanded {commanded_hz:.3g} Hz, measured {measured_hz:.3g} Hz for "
            f"{stamp_s - self._slow_since_s:.1f} s"
        )
        return True
