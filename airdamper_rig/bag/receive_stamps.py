"""Log times of recorded messages from their DDS receive times (pure arithmetic, integer ns).

A receive time is on this host's system clock. Without sim time it is the log time. With sim time it is
carried over to sim time (sim now - system now + receive time) and kept within the sim time since the last
drain (at most ``MAX_SIM_LAG_NS`` back), so a drain never stamps before the previous one or after sim now.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_SIM_LAG_NS = 10**9  # the oldest sim time a drain may stamp, behind sim now [ns]
LATEST_NS = 2**63 - 1


@dataclass(frozen=True)
class StampWindow:
    """One drain's stamping: ``receive + shift_ns``, clamped to ``[low_ns, high_ns]``."""

    shift_ns: int = 0
    low_ns: int = 0
    high_ns: int = LATEST_NS

    @classmethod
    def on_sim_time(cls, sim_now_ns: int, system_now_ns: int, last_sim_ns: int) -> StampWindow:
        """The window of a drain at sim time ``sim_now_ns`` (system clock ``system_now_ns``) after one at
        ``last_sim_ns``."""
        low = max(last_sim_ns, sim_now_ns - MAX_SIM_LAG_NS)
        return cls(sim_now_ns - system_now_ns, low, sim_now_ns)

    def stamp(self, received_ns: int) -> int:
        """The log time [ns] of a message received at ``received_ns`` (system clock)."""
        return min(max(received_ns + self.shift_ns, self.low_ns), self.high_ns)
