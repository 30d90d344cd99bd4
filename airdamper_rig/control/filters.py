"""Discrete filters for irregularly sampled signals (dt from the sample stamps)."""

from __future__ import annotations

import math


class LowPassFilter:
    """``order`` cascaded first-order low-pass sections with cutoff ``cutoff_hz`` [Hz] each.

    Exact discretisation per step (alpha = 1 - exp(-2 pi fc dt)), so it stays stable for any dt > 0.
    The first sample initialises every section (no start-up transient).
    """

    def __init__(self, cutoff_hz: float, order: int = 2) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"cutoff_hz must be finite and > 0, got {cutoff_hz}")
        if order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        self.cutoff_hz = cutoff_hz
        self.order = order
        self._state: list[float] | None = None

    @property
    def value(self) -> float | None:
        return None if self._state is None else self._state[-1]

    def reset(self, value: float | None = None) -> None:
        self._state = None if value is None else [value] * self.order

    def update(self, x: float, dt_s: float) -> float:
        """Filter one sample taken ``dt_s`` [s] after the previous one; returns the output."""
        if self._state is None:
            self._state = [x] * self.order
            return x
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * max(dt_s, 0.0))
        value = x
        for i in range(self.order):
            self._state[i] += alpha * (value - self._state[i])
            value = self._state[i]
        return value

    def gain_at(self, frequency_hz: float) -> float:
        """Magnitude response at ``frequency_hz`` (continuous-time approximation)."""
        return float((1.0 + (frequency_hz / self.cutoff_hz) ** 2) ** (-self.order / 2))


class RateLimiter:
    """Moves an output towards a target at no more than ``rate_per_s`` units per second."""

    def __init__(self, rate_per_s: float, value: float = 0.0) -> None:
        self.rate_per_s = rate_per_s
        self.value = value

    def step(self, target: float, dt_s: float) -> float:
        step = self.rate_per_s * max(dt_s, 0.0)
        self.value += max(-step, min(step, target - self.value))
        return self.value
