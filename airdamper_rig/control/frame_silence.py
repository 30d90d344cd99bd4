"""How long the pressure board has been silent, for the pressure loop's watchdog (pure, SI units).

On hardware the tank moves in wall time: the silence is the steady clock since the last frame was handled.

On sim time the tank moves only while the plant advances, so the silence is the *plant* time that passed
since the last frame was handled (the newest /clock tick then and now), never wall time:

- a plant that stalls (a starved sim_plant, a paused clock) does not move the tank: no silence;
- frames that wait unread in the controller's own input while it catches up with a backlog are handled
  with old stamps, but each handling resets the silence: the controller's own lag is not the board's
  silence (judging ``now - stamp of the last frame`` would count that lag, and closed the valve ten times a
  second on a loaded machine);
- a board that stops sending while the plant runs (a failed transducer, a lost link) is silent in plant
  time, as the tank then moves: the hold starts after ``pressure_timeout_s`` of it.
"""

from __future__ import annotations

import math


class FrameSilence:
    """Seconds without a handled pressure frame: steady clock on hardware, plant time on sim time."""

    def __init__(self, sim_time: bool) -> None:
        self.sim_time = sim_time
        self._wall_s = math.nan  # steady clock at the last handled frame [s]
        self._plant_s: float | None = None  # newest plant time (/clock) at the last handled frame [s]

    def frame(self, wall_s: float, plant_s: float | None) -> None:
        """A frame was handled at steady time ``wall_s`` [s], the newest plant time then ``plant_s`` [s]
        (None: no /clock yet, or none since a reconnect)."""
        self._wall_s = wall_s
        self._plant_s = plant_s

    def silent_s(self, wall_s: float, plant_s: float | None) -> float:
        """The silence [s] at steady time ``wall_s`` with the newest plant time ``plant_s`` (sim time)."""
        if not self.sim_time:
            return wall_s - self._wall_s if math.isfinite(self._wall_s) else 0.0
        if plant_s is None:
            return 0.0  # no plant clock: no physics runs
        if self._plant_s is None or plant_s < self._plant_s:  # first tick, or a restarted plant
            self._plant_s = plant_s
            return 0.0
        return plant_s - self._plant_s
