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

import itertools
import math
import threading
import time
from collections import deque
from collections.abc import Callable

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
        self._observe(d, host_time_s)
        mapped = d + self.predicted_offset(d)
        last = self._last_mapped
        if last is not None and d > last[0]:
            # Stay strictly increasing while the estimate converges: at least half the device interval.
            mapped = max(mapped, last[1] + 0.5 * (d - last[0]))
        self._last_mapped = (d, mapped)
        return mapped

    def _observe(self, d: float, host_time_s: float) -> None:
        """Enter the receipt of the sample at device time ``d`` into the fit."""
        self._add(d, host_time_s - d)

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


class TickClock:
    """A stepped host clock known from its ticks (sim time from /clock), read through a reference clock.

    Each tick is a pair (host time t, reference time r at which it was published; for /clock the
    publisher's source timestamp on the system clock: the same for every subscriber, unlike receipt times).
    ``bound(r)`` is the first tick published after ``r``: data received at ``r`` was produced before that
    tick, so its host time is at most this (the sim plant writes a chunk's frames before the next /clock,
    which may come after one or more chunks; it never writes data from beyond its next tick). The bound is
    exact for the last sample read before a tick, identical in every process, robust to lost ticks, and
    known only once the next tick has arrived. ``now(r)`` is the estimate at once: the newest tick advanced
    at the rate of the last ``window_s``, at most ``max_ahead_s`` past it (a paused clock stays paused). A
    tick backwards in one clock only restarts the record (``resets``); one older in both is ignored.
    Thread-safe: ticks come from one thread, reads from another.
    """

    def __init__(
        self, window_s: float = 2.0, max_ahead_s: float = 0.25, reference_now: Callable[[], float] = time.time
    ) -> None:
        if not (window_s > 0 and max_ahead_s > 0):
            raise ValueError(f"TickClock needs window_s > 0, max_ahead_s > 0; got {window_s}, {max_ahead_s}")
        self.window_s = window_s
        self.max_ahead_s = max_ahead_s
        self.reference_now = reference_now
        self.resets = 0
        self._ticks: deque[tuple[float, float]] = deque()  # (reference [s], host time [s]), both increasing
        self._not_before_s = -math.inf  # ticks published before this belong to an old clock source
        self._lock = threading.Lock()

    def restart(self, reference_s: float) -> None:
        """Forget every tick and ignore those published before ``reference_s`` (e.g. a board reconnected: the
        sim plant may have restarted with its clock from 0); ``now`` is None until a newer tick arrives."""
        with self._lock:
            self._ticks.clear()
            self._not_before_s = reference_s
            self.resets += 1

    def add(self, host_time_s: float, reference_s: float) -> None:
        """One tick: host time ``host_time_s`` was published at reference time ``reference_s``."""
        with self._lock:
            ticks = self._ticks
            if reference_s < self._not_before_s:
                return  # from before a restart of the record
            if ticks and reference_s < ticks[-1][0] and host_time_s <= ticks[-1][1]:
                return  # an old tick delivered late: nothing new
            if ticks and (host_time_s < ticks[-1][1] or reference_s < ticks[-1][0]):
                ticks.clear()
                self.resets += 1
            ticks.append((reference_s, host_time_s))
            while len(ticks) > 2 and ticks[1][0] < reference_s - self.window_s:
                ticks.popleft()

    def bound(self, reference_s: float) -> float | None:
        """Host time of the first tick published after ``reference_s``; None until one has arrived, or when
        ``reference_s`` is older than the record."""
        with self._lock:
            ticks = self._ticks
            if not ticks or reference_s >= ticks[-1][0] or reference_s < ticks[0][0]:
                return None
            i = len(ticks) - 1
            while ticks[i - 1][0] > reference_s:  # receipts are recent: search back from the newest tick
                i -= 1
            return ticks[i][1]

    def now(self, reference_s: float | None = None) -> float | None:
        """Estimated host time now (or at ``reference_s``); None before the first tick."""
        reference_s = self.reference_now() if reference_s is None else reference_s
        with self._lock:
            if not self._ticks:
                return None
            (r0, t0), (r1, t1) = self._ticks[0], self._ticks[-1]
        rate = (t1 - t0) / (r1 - r0) if r1 > r0 else 1.0
        return t1 + min(max(0.0, rate * (reference_s - r1)), self.max_ahead_s)


class DeferredClockMapper(ClockMapper):
    """A :class:`ClockMapper` for a host clock read off a :class:`TickClock` a little later.

    Each receipt is stamped on the reference clock when it happens and enters the fit once the tick clock
    bounds it (``TickClock.bound``): then ``bound - d`` is never below the true offset and equals it for
    the samples that close a tick. So each bucket keeps its lowest point and the line is the lower envelope
    of the buckets (the edge of their lower convex hull under the window's mean device time: the highest
    line below every bucket, as in convex-hull clock synchronisation), not a least-squares fit. The
    ``host_time_s`` passed to ``map`` (the estimate at receipt) serves only the jump test and the stamps
    before any receipt is bounded. Receipts not bounded within ``max_pending_s`` are dropped (``unplaced``).

    The bound is exact only for a receipt that beat its chunk's tick, a race a busy reader loses for tens
    of seconds at a time; the envelope then tilts through the few exact points and the stamps drift by up
    to a millisecond. A clock source that knows the board's counter (the sim plant, on /sim/board_clock)
    therefore also gives exact (counter, host time) pairs, ``add_reference``: they enter the envelope as
    points without latency (``references_accepted``). A pair that does not fit the board as it is now
    (another counter epoch, a restarted board) is dropped (``references_rejected``).
    """

    def __init__(self, clock: TickClock, max_pending_s: float = 2.0, **kwargs: float) -> None:
        self.clock = clock
        self.max_pending_s = max_pending_s
        self.unplaced = 0
        self._references: deque[tuple[int, float]] = deque()  # from add_reference, any thread
        self.references_accepted = 0
        self.references_rejected = 0
        super().__init__(**{"quantile": 0.0, **kwargs})

    def reset(self, count: bool = True) -> None:
        super().reset(count)
        self._pending: deque[tuple[float, float]] = deque()  # (device time [s], reference time [s])
        self._exact: deque[tuple[float, float]] = deque()  # accepted references: (device time, offset) [s]

    def add_reference(self, device_time_us: int, host_time_s: float) -> None:
        """An exact pair: the board's counter read ``device_time_us`` (as its frames carry it, wrapped at
        2^32) at host time ``host_time_s``. Thread-safe; it enters the fit with the next receipt."""
        self._references.append((int(device_time_us), float(host_time_s)))

    def _take_references(self, d_now: float) -> None:
        """Accept the pairs that arrived: each unwrapped next to the newest receipt, and only when it is
        within ``window_s`` of it and within ``jump_s`` of the current offset (else another epoch)."""
        while self._references:
            raw, host = self._references.popleft()
            d = self._unwrapped_near(raw)
            offset = host - d if d is not None else math.nan
            known = self.predicted_offset(d) if d is not None else math.nan
            if d is None or abs(d - d_now) > self.window_s or not abs(offset - known) <= self.jump_s:
                self.references_rejected += 1
                continue
            self._floor = min(self._floor, offset)
            self._exact.append((d, offset))
            self.references_accepted += 1
        while self._exact and self._exact[0][0] < d_now - self.window_s:
            self._exact.popleft()

    def _unwrapped_near(self, raw_us: int) -> float | None:
        """Device time [s] of the counter value ``raw_us`` nearest the newest receipt (no state change)."""
        if self._last_raw_us is None:
            return None
        half = DEVICE_TIME_MODULUS_US // 2
        delta = (raw_us - self._last_raw_us + half) % DEVICE_TIME_MODULUS_US - half
        return (self._last_raw_us + self._wraps * DEVICE_TIME_MODULUS_US + delta) * 1e-6

    def _observe(self, d: float, host_time_s: float) -> None:
        now = self.clock.reference_now()
        self._pending.append((d, now))
        while self._pending:
            d_pending, reference = self._pending[0]
            host = self.clock.bound(reference)
            if host is None and now - reference < self.max_pending_s:
                break
            self._pending.popleft()
            if host is None:
                self.unplaced += 1
            else:
                self._add(d_pending, host - d_pending)
        if not math.isfinite(self._floor):
            self._floor = host_time_s - d  # nothing bounded yet: the first stamps follow the estimate
        self._take_references(d)

    def _bucket_value(self, points: list[tuple[float, float]]) -> tuple[float, float]:
        """The bucket's lowest point (device time and offset of the same receipt)."""
        return min(points, key=lambda p: p[1])

    def _refit(self) -> None:
        points = sorted([*self._buckets, *self._exact])
        if len(points) < 3:
            super()._refit()
            return
        self._fit = _lower_envelope(points, self.max_drift)


def _lower_envelope(points: list[tuple[float, float]], max_slope: float) -> tuple[float, float, float]:
    """Highest line below all (d, offset) points (d increasing) at their mean d, as (d_mean, offset at
    d_mean, slope); the slope is clamped to +/- ``max_slope``."""
    hull: list[tuple[float, float]] = []
    for p in points:
        while len(hull) >= 2 and _cross(hull[-2], hull[-1], p) <= 0:
            hull.pop()
        hull.append(p)
    d_mean = sum(p[0] for p in points) / len(points)
    slope = 0.0
    for (d0, o0), (d1, o1) in itertools.pairwise(hull):
        if d1 > d0 and d0 <= d_mean <= d1:
            slope = (o1 - o0) / (d1 - d0)
            break
    slope = max(-max_slope, min(max_slope, slope))
    offset = min(o + slope * (d_mean - d) for d, o in points)
    return d_mean, offset, slope


def _cross(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
