"""Sample instants of one board (pure): a fixed-rate grid in plant time that follows rate changes."""

from __future__ import annotations

import math

import numpy as np

from airdamper_rig.model.geometry import check_positive


class Schedule:
    """Sample instants ``base_s + k / rate_hz`` (integer k), taken in order chunk by chunk.

    A rate change at ``t_s`` keeps the grid anchored at the last instant taken and continues with the first
    instant of the new grid after ``t_s``: instants before the change were sampled at the old rate, and no
    instant in the past can ever be due again.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(check_positive("rate_hz", rate_hz))
        self.base_s = 0.0
        self.next_k = 0

    def _at(self, k: int) -> float:
        return self.base_s + k / self.rate_hz

    def _at_all(self, k: np.ndarray) -> np.ndarray:
        """``_at`` for many k (the same floating-point operations, so the same instants)."""
        return self.base_s + k / self.rate_hz

    def set_rate(self, rate_hz: float, t_s: float) -> bool:
        """Sample at ``rate_hz`` after plant time ``t_s`` (every instant up to ``t_s`` is taken by now);
        True if the rate changed. Before the first instant is taken the grid still starts at ``base_s``."""
        if rate_hz == self.rate_hz:
            return False
        rate = float(check_positive("rate_hz", rate_hz))
        if self.next_k == 0:
            self.rate_hz = rate
            return True
        self.base_s = self._at(self.next_k - 1)
        self.rate_hz = rate
        self.next_k = max(1, self._last_k(t_s) + 1)
        return True

    def _last_k(self, t_s: float) -> int:
        """The largest k with ``base_s + k / rate_hz <= t_s`` (exact in floating point, as ``_at`` rounds)."""
        k = math.floor((t_s - self.base_s) * self.rate_hz)
        while self._at(k) > t_s:
            k -= 1
        while self._at(k + 1) <= t_s:
            k += 1
        return k

    def take(self, t_until_s: float) -> np.ndarray:
        """The untaken instants up to ``t_until_s`` (inclusive); they count as taken."""
        k_last = self._last_k(t_until_s)
        if k_last < self.next_k:
            return np.empty(0)
        times = self._at_all(np.arange(self.next_k, k_last + 1))
        self.next_k = k_last + 1
        return times
