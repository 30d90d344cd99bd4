"""What a sweep hears from the graph: pressure, setpoint, transmissibility points, dwell records, boards."""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from airdamper_rig import contract
from airdamper_rig.estimation.dwell import DwellRecord
from airdamper_rig.estimation.sweep_plan import NodeStarts, pressure_settled
from airdamper_rig.runfolder import board_identities

if TYPE_CHECKING:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64MultiArray, String


@dataclass
class SweepObserver:
    """The sweep's view of the graph (callbacks run on the client's spin thread; ``arrived`` wakes the sweep
    the moment a point or a dwell record comes)."""

    pressure: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2000))  # (stamp s, Pa)
    setpoint_pa: float = math.nan
    expected_setpoint_pa: float = math.nan
    points: list[dict[str, float]] = field(default_factory=list)
    dwells: list[DwellRecord] = field(default_factory=list)
    bad_dwell_messages: int = 0
    arrived: threading.Event = field(default_factory=threading.Event)
    starts: NodeStarts = field(default_factory=NodeStarts)
    boards: dict[str, dict[str, str]] = field(default_factory=dict)  # node -> its board's IDN (diagnostics)
    pressure_fault: str = ""  # the pressure controller's latched fault, as its diagnostics say ('' = none)

    def expect_setpoint(self, setpoint_pa: float) -> None:
        """From now on, settle only on this setpoint and on pressure samples received after this call."""
        self.expected_setpoint_pa = setpoint_pa
        self.pressure.clear()

    def on_pressure(self, msg: FluidPressure) -> None:
        self.pressure.append((contract.stamp_s(msg.header.stamp), msg.fluid_pressure))

    def on_setpoint(self, msg: FluidPressure) -> None:
        self.setpoint_pa = msg.fluid_pressure

    def on_point(self, msg: Float64MultiArray) -> None:
        from airdamper_rig.nodes.transmissibility_msgs import msg_to_rows

        self.points.extend(msg_to_rows(msg))
        self.arrived.set()

    def on_dwell(self, msg: String) -> None:
        try:
            self.dwells.append(DwellRecord.from_json(msg.data))
        except ValueError:
            self.bad_dwell_messages += 1
        self.arrived.set()

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Keep each hardware node's board identity (the board_idn value of its status), and the pressure
        controller's latched fault (its status while its loop is in state ``fault``)."""
        self.boards.update(board_identities(msg.status))
        for status in msg.status:
            if status.name.rsplit("/", 1)[-1] == "pressure_controller":
                state = next((kv.value for kv in status.values if kv.key == "state"), "")
                self.pressure_fault = status.message if state == "fault" else ""

    def pressure_settled(self, window_s: float, rel_tol: float) -> bool:
        """True when all pressure samples of the last window_s (stamp time) are within rel_tol of setpoint."""
        if abs(self.setpoint_pa - self.expected_setpoint_pa) > 1e-3 * self.expected_setpoint_pa:
            return False  # the controller still publishes the previous setpoint
        return pressure_settled(list(self.pressure), self.setpoint_pa, window_s, rel_tol)

    def last_stamp_s(self) -> float:
        """Stamp of the newest pressure sample [s] (NaN before the first)."""
        return self.pressure[-1][0] if self.pressure else math.nan

    def last_pressure_pa(self) -> float:
        """The newest pressure sample [Pa abs] (NaN before the first)."""
        return self.pressure[-1][1] if self.pressure else math.nan
