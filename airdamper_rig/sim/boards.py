"""What the simulated rig needs of a board (pure): one interface for the emulated boards
(devices/emulators.py) and the firmware images in their simavr harnesses (sim/firmware_boards.py), so the rig
never asks which it drives.

Every board has a port for its host, takes the plant's samples at its ``sample_rate_hz`` of plant time
(``emit``, per kind below), answers its host at ``service`` and writes its frames at ``flush``. What a board
does to the plant is read as plain values: the cam board's speed command (an ideal speed-controlled drive)
or its H-bridge duty (the DC motor), the pressure board's valve opening. A board in lockstep with the plant
(``lockstep_period_s`` > 0: the actuating firmware boards) is run to the plant's time after every period of
plant time (``exchange``), before the plant goes on with what it then drives.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


class SimBoard(Protocol):
    """What every board of the sim rig has."""

    name: str
    sample_rate_hz: float  # where the rig takes the plant's samples for it [Hz of plant time]
    buffer_output: bool  # frames wait for ``flush`` (the rig writes each board's frames at once)

    @property
    def port(self) -> str: ...

    @property
    def backlog_lines(self) -> int:
        """Frames a connected host has left unread (the rig holds the plant above a limit)."""
        ...

    @property
    def host_connected(self) -> bool: ...

    def service(self) -> None:
        """Answer the host (non-blocking)."""

    def refresh(self) -> None:
        """While the plant holds: bring ``backlog_lines`` and ``host_connected`` up to date (a board that
        counts them only as it runs would otherwise hold the plant for good once its host dies)."""

    def flush(self) -> None:
        """Write the frames held for the host."""

    def inject_fault(self, fault: str, **options: float) -> None: ...

    def clear_faults(self) -> None: ...

    def close(self) -> None: ...


class LvdtSimBoard(SimBoard, Protocol):
    def emit(self, t_s: float, position_m: float) -> None:
        """The conditioned LVDT position [m] at plant time ``t_s``."""


class CamSimBoard(SimBoard, Protocol):
    commanded_speed_hz: float  # what the speed-controlled drive is told [rev/s] (bridge_duty None)
    bridge_duty: float | None  # -1..1 on the motor's H-bridge, or None: a speed-controlled drive

    def emit(self, t_s: float, angle_rad: float, speed_rad_s: float) -> None:
        """The cam shaft's angle [rad, wrapped to 0..2 pi] and speed [rad/s] at plant time ``t_s``."""


class PressureSimBoard(SimBoard, Protocol):
    valve_command: float  # the valve opening the board applies: -1 full vent .. +1 full fill

    def emit(self, t_s: float, reading_pa: float | None) -> None:
        """The transducer's reading [Pa abs] at plant time ``t_s`` (None: it has failed silent)."""


@runtime_checkable
class LockstepBoard(Protocol):
    """A board whose code runs in step with the plant: what it drives follows from its run."""

    lockstep_period_s: float  # plant time between two exchanges (a multiple of the plant quantum) [s]

    def exchange(self, t_s: float, state: np.ndarray) -> None:
        """The plant is at ``t_s`` in ``state`` (model/plant.py's vector): run the board's code to ``t_s``
        (blocking); what it drives is then current."""


@runtime_checkable
class SupplyBoard(Protocol):
    """A board with a brown-out detector on its supply (the firmware boards)."""

    def set_supply_low(self, low: bool) -> None:
        """The supply dips below the brown-out level (held in reset) or is back (the board boots)."""


@runtime_checkable
class CountedBoard(Protocol):
    """A board whose device-time counter the simulation knows exactly (a firmware image in lockstep)."""

    def counter_us(self, t_s: float) -> int | None:
        """Its counter [us, wrapped as the protocol carries it] at plant time ``t_s``; None while it has none
        (booting, held in reset)."""
