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
        rate = float(check_positive("rate_hz", rate_hz))
        if rate == self.rate_hz:
            return False
        if self.next_k == 0:
            self.rate_hz = rate
            return True
        self.base_s = self._at(self.next_k - 1)
        self.rate_hz = rate
        k = max(1, math.ceil((t_s - self.base_s) * rate))
        while self._at(k) <= t_s:
            k += 1
        while k > 1 and self._at(k - 1) > t_s:
            k -= 1
        self.next_k = k
        return True

    def take(self, t_until_s: float) -> np.ndarray:
        """The untaken instants up to ``t_until_s`` (inclusive); they count as taken."""
        k1 = math.floor((t_until_s - self.base_s) * self.rate_hz) + 2
        times = self._at_all(np.arange(self.next_k, max(self.next_k, k1)))
        times = times[times <= t_until_s]
        self.next_k += times.size
        return times
