"""Real-time pacing of the plant: how much plant time to advance per wall-clock tick (pure)."""

from __future__ import annotations

from airdamper_rig.model.geometry import check_positive


class Pacer:
    """Plant time follows wall time x ``real_time_factor``; it holds (never skips) when told to.

    When the plant falls behind by more than ``max_lag_s`` of wall time (the machine cannot keep up) the
    reference is rebased: the plant runs slower than asked instead of bursting to catch up.
    """

    def __init__(self, real_time_factor: float, max_chunk_s: float, max_lag_s: float = 0.2) -> None:
        self.real_time_factor = float(check_positive("real_time_factor", real_time_factor))
        self.max_chunk_s = float(check_positive("max_chunk_s", max_chunk_s))
        self.max_lag_s = float(check_positive("max_lag_s", max_lag_s))
        self._wall_ref: float | None = None
        self._plant_ref = 0.0
        self.held = False
        self.rebases = 0

    def set_real_time_factor(self, real_time_factor: float) -> None:
        self.real_time_factor = float(check_positive("real_time_factor", real_time_factor))
        self._wall_ref = None

    def chunk(self, wall_s: float, plant_s: float, hold: bool = False) -> float:
        """Plant time [s] to advance now (0 while ``hold``: e.g. a connected host is not reading)."""
        self.held = hold
        if self._wall_ref is None or hold:
            self._wall_ref, self._plant_ref = wall_s, plant_s
            return 0.0
        due = self._plant_ref + (wall_s - self._wall_ref) * self.real_time_factor - plant_s
        if due > self.max_lag_s * self.real_time_factor:
            step = min(due, self.max_chunk_s)
            self._wall_ref, self._plant_ref = wall_s, plant_s + step
            self.rebases += 1
            return step
        return max(0.0, min(due, self.max_chunk_s))
