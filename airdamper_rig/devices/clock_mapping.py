"""Device time -> host (ROS) time: a lower-envelope fit that is robust to latency jitter, drift and restarts.

Each sample gives a pair (device time d, host receipt time h). The receipt lags the sample instant by a
latency >= some floor, so ``h - d`` scatters *above* a line ``a + b d`` (offset plus drift). The mapper keeps
a low quantile (``quantile``, default 1 %) of ``h - d`` per bucket of device time (the least-delayed
samples; a quantile rather than the minimum is robust to a host clock that advances in steps, as sim time
does), fits a line through the bucket values of the last ``window_s`` and maps ``d -> d + a + b d``. Two
boards sampling at the same instants and read by the same host see the same latency distribution, so their
mapped stamps agree far better than their receipt times.
Device restarts (counter jumps back) and host clock jumps reset the fit; 32-bit counter wraps are
unwrapped.
Between resets the mapped stamps are strictly increasing, also while the fit is still converging.
"""

from __future__ import annotations

import math
from collections import deque

from airdamper_rig.devices.protocol import DEVICE_TIME_MODULUS_US


class ClockMapper:
    """Maps a board's microsecond counter to host seconds (see module docstring)."""

    def __init__(
        self,
        bucket_s: float = 0.5,
        window_s: float = 30.0,
        jump_s: float = 0.5,
        max_drift_ppm: float = 1000.0,
        quantile: float = 0.01,
    ) -> None:
        if not (0 < bucket_s < window_s and jump_s > 0 and max_drift_ppm > 0 and 0 <= quantile < 1):
            raise ValueError(
                "ClockMapper needs 0 < bucket_s < window_s, jump_s > 0, max_drift_ppm > 0, 0 <= quantile < 1"
            )
        self.quantile = quantile
        self.bucket_s = bucket_s
        self.window_s = window_s
        self.jump_s = jump_s
        self.max_drift = max_drift_ppm * 1e-6
        self.resets = 0
        self.reset(count=False)

    def reset(self, count: bool = True) -> None:
        """Forget the fit (call on a known device restart)."""
        if count:
            self.resets += 1
        self._last_raw_us: int | None = None
        self._wraps = 0
        self._buckets: deque[tuple[float, float]] = deque()  # (device time [s], min offset [s])
        self._bucket_index: int | None = None
        self._bucket_points: list[tuple[float, float]] = []
        self._fit: tuple[float, float, float] | None = None  # (d_ref, offset at d_ref, slope)
        self._floor = math.inf  # running minimum offset while there is no fit yet
        self._high_run = 0
        self._last_mapped: tuple[float, float] | None = None

    def device_seconds(self, device_time_us: int) -> float:
        """Unwrapped device time [s]; a backwards step that is not a wrap is a restart and resets the fit."""
        raw = int(device_time_us)
        if self._last_raw_us is not None and raw < self._last_raw_us:
            if self._last_raw_us - raw > DEVICE_TIME_MODULUS_US // 2:
                self._wraps += 1
            else:
                self.reset()
        self._last_raw_us = raw
        return (raw + self._wraps * DEVICE_TIME_MODULUS_US) * 1e-6

    def predicted_offset(self, d_s: float) -> float:
        """Current estimate of host - device time [s] at device time ``d_s``."""
        if self._fit is None:
            return self._floor
        d_ref, offset, slope = self._fit
        return offset + slope * (d_s - d_ref)

    def map(self, device_time_us: int, host_time_s: float) -> float:
        """Host time [s] of the sample stamped ``device_time_us``, given its receipt time ``host_time_s``."""
        d = self.device_seconds(device_time_us)
        offset = host_time_s - d
        if self._fit is not None or math.isfinite(self._floor):
            excess = offset - self.predicted_offset(d)
            # Arriving earlier than the floor by a lot, or persistently far later: the clocks jumped.
            self._high_run = self._high_run + 1 if excess > self.jump_s else 0
            if excess < -self.jump_s or self._high_run > 50:
                self.reset()
                self._last_raw_us = int(device_time_us)
        self._add(d, offset)
        mapped = d + self.predicted_offset(d)
        last = self._last_mapped
        if last is not None and d > last[0]:
            # Stay strictly increasing while the estimate converges: at least half the device interval.
            mapped = max(mapped, last[1] + 0.5 * (d - last[0]))
        self._last_mapped = (d, mapped)
        return mapped

    def _add(self, d: float, offset: float) -> None:
        self._floor = min(self._floor, offset)
        index = math.floor(d / self.bucket_s)
        if self._bucket_index is None:
            self._bucket_index = index
        if index != self._bucket_index:
            if self._bucket_points:
                self._buckets.append(self._bucket_value(self._bucket_points))
            self._bucket_index, self._bucket_points = index, []
            while self._buckets and self._buckets[0][0] < d - self.window_s:
                self._buckets.popleft()
            self._refit()
        self._bucket_points.append((d, offset))

    def _bucket_value(self, points: list[tuple[float, float]]) -> tuple[float, float]:
        """(mean device time, ``quantile`` of the offsets) of one bucket."""
        offsets = sorted(p[1] for p in points)
        return sum(p[0] for p in points) / len(points), offsets[int(self.quantile * (len(offsets) - 1))]

    def _refit(self) -> None:
        points = list(self._buckets)
        if len(points) < 3:
            self._fit = (points[-1][0], min(p[1] for p in points), 0.0) if points else None
            return
        fit = _line(points, self.max_drift)
        # Drop late buckets (a stalled host delays a whole bucket) and fit again.
        residuals = [p[1] - (fit[1] + fit[2] * (p[0] - fit[0])) for p in points]
        ordered = sorted(residuals)
        median = ordered[len(ordered) // 2]
        mad = sorted(abs(r - median) for r in residuals)[len(residuals) // 2]
        limit = median + max(3.0 * mad, 200e-6)
        kept = [p for p, r in zip(points, residuals, strict=True) if r <= limit]
        self._fit = _line(kept, self.max_drift) if len(kept) >= 3 else fit


def _line(points: list[tuple[float, float]], max_slope: float) -> tuple[float, float, float]:
    """Least-squares line through (d, offset) points as (d_mean, offset at d_mean, clamped slope)."""
    n = len(points)
    d_mean = sum(p[0] for p in points) / n
    o_mean = sum(p[1] for p in points) / n
    sdd = sum((p[0] - d_mean) ** 2 for p in points)
    slope = sum((p[0] - d_mean) * (p[1] - o_mean) for p in points) / sdd if sdd > 0 else 0.0
    return d_mean, o_mean, max(-max_slope, min(max_slope, slope))
