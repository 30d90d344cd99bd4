"""Integration ahead of the loop: one LSODA run over a horizon of constant inputs, consumed chunk by chunk.

LSODA restarts cost more than the integration of a 10 ms chunk, so the rig integrates ``horizon_s`` ahead
(states at every sample instant and at every multiple of the plant quantum) and only restarts, from the
exact state at the current quantum, when the inputs or the sample instants change. The look-ahead grows
with the time the inputs have stayed constant, so frequent input changes waste little.
"""

from __future__ import annotations

import math

import numpy as np

from airdamper_rig.model.geometry import check_positive
from airdamper_rig.model.plant import Plant, PlantInputs


class Schedule:
    """Sample instants ``base_s + k period`` (integer k), so peeking ahead and taking agree bit for bit."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(check_positive("rate_hz", rate_hz))
        self.base_s = 0.0
        self.next_k = 0

    def set_rate(self, rate_hz: float) -> bool:
        """Change the rate from the last taken instant on; True if it changed."""
        if float(rate_hz) == self.rate_hz:
            return False
        if self.next_k > 0:
            self.base_s = self.base_s + (self.next_k - 1) / self.rate_hz
            self.next_k = 1
        self.rate_hz = float(check_positive("rate_hz", rate_hz))
        return True

    def _at(self, k: np.ndarray) -> np.ndarray:
        return self.base_s + k / self.rate_hz

    def between(self, t_after_s: float, t_until_s: float) -> np.ndarray:
        """Instants in (t_after_s, t_until_s] not yet taken."""
        k0 = max(self.next_k, math.floor((t_after_s - self.base_s) * self.rate_hz) - 1)
        k1 = math.floor((t_until_s - self.base_s) * self.rate_hz) + 2
        times = self._at(np.arange(k0, max(k0, k1)))
        return times[(times > t_after_s) & (times <= t_until_s)]

    def take(self, t_until_s: float) -> np.ndarray:
        """The untaken instants up to ``t_until_s`` (inclusive); they count as taken."""
        k1 = math.floor((t_until_s - self.base_s) * self.rate_hz) + 2
        times = self._at(np.arange(self.next_k, max(self.next_k, k1)))
        times = times[times <= t_until_s]
        self.next_k += times.size
        return times


class Horizon:
    """Plant states precomputed at known instants for the current inputs; restarts when they change."""

    def __init__(self, plant: Plant, quantum_s: float, horizon_s: float) -> None:
        self.plant = plant
        self.quantum_s = float(check_positive("quantum_s", quantum_s))
        self.horizon_s = float(check_positive("horizon_s", horizon_s))
        self._times = np.array([plant.t_s])
        self._states = plant.state[np.newaxis, :].copy()
        self._key: object = None
        self._steady_since_s = plant.t_s
        self.restarts = 0

    def state_at(self, t_s: float) -> np.ndarray:
        """State at a precomputed instant (a quantum boundary or a sample instant)."""
        i = int(np.searchsorted(self._times, t_s))
        if i >= self._times.size or self._times[i] != t_s:
            raise KeyError(f"no precomputed state at t = {t_s!r} s")
        return np.asarray(self._states[i])

    def prepare(
        self, t_now_s: float, t_end_s: float, inputs: PlantInputs, key: object, schedules: list[Schedule]
    ) -> None:
        """Make states available on (t_now_s, t_end_s] for ``inputs``; ``key`` identifies inputs + rates."""
        if key != self._key:
            self._restart(t_now_s)
            self._key = key
            self._steady_since_s = t_now_s
        self._drop_before(t_now_s)
        if self.plant.t_s < t_end_s:
            # look ahead as far as the inputs have already stayed constant (up to horizon_s): little work is
            # thrown away when a host changes them often, few restarts when it does not
            ahead = min(self.horizon_s, 2.0 * (t_now_s - self._steady_since_s))
            self._extend(max(t_end_s, self.plant.t_s + ahead), inputs, schedules)

    def states(self, times: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self._times, times)
        if idx.size and (idx[-1] >= self._times.size or np.any(self._times[idx] != times)):
            raise KeyError("sample instants outside the precomputed horizon")
        return self._states[idx]

    def _restart(self, t_now_s: float) -> None:
        if self.plant.t_s != t_now_s:
            self.plant.state = self.state_at(t_now_s).copy()
            self.plant.t_s = t_now_s
            self.restarts += 1
        self._times = np.array([t_now_s])
        self._states = self.plant.state[np.newaxis, :].copy()

    def _drop_before(self, t_now_s: float) -> None:
        keep = int(np.searchsorted(self._times, t_now_s))
        self._times, self._states = self._times[keep:], self._states[keep:]

    def _extend(self, t_until_s: float, inputs: PlantInputs, schedules: list[Schedule]) -> None:
        q = self.quantum_s
        t0 = self.plant.t_s
        n_until = math.ceil(t_until_s / q - 1e-9)
        t_until = n_until * q
        grid = np.arange(round(t0 / q) + 1, n_until + 1) * q
        times = np.unique(np.concatenate([grid, *(s.between(t0, t_until) for s in schedules)]))
        states = self.plant.advance(t_until, inputs, times)
        self._times = np.concatenate([self._times, times])
        self._states = np.concatenate([self._states, states])
