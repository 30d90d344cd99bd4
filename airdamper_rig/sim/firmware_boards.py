"""Firmware boards in the simulated rig: the real LVDT image under simavr, in lockstep with the plant.

``sim_plant`` with ``firmware_boards: lvdt_base,lvdt_sprung`` swaps those emulators for
:class:`FirmwareLvdtBoard`. To the rig such a board looks like an emulator (``emit`` / ``service``): the
rig "samples" it on a fixed input grid (``INPUT_GRID_HZ``, plant time) with the LVDT sensor model, the board
turns each position into the conditioner's voltage (0..5 V for -25..+25 mm), and on the next ``service``
sends those points to its harness (``PTS``) and advances the AVR to one grid step short of the last
(``RUN``). The firmware then samples ADC0 whenever its own timer says, at its own rate, on its own crystal
(``clock_ppm``), and the harness interpolates the grid for every conversion. The run overlaps the rig's next
chunk (it is answered at the following ``service``), so the plant and the AVR use both cores. Device time
is the AVR's; the host driver maps it like any board's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from airdamper_rig.devices.emulators import BoardEmulator
from airdamper_rig.devices.firmware import FirmwareBoard
from airdamper_rig.parameters import ParameterSpec, ParameterTable
from airdamper_rig.sim.rig import SimConfig, board_links, open_boards

INPUT_GRID_HZ = 2000.0  # ADC input points per plant second (linear interpolation error < 5e-5 at 6 Hz)
VOLTS_PER_METER = 100.0  # conditioner: 5 V over the 50 mm span, 2.5 V at the centre
FIRMWARE_SIM_BOARDS = ("lvdt_base", "lvdt_sprung")
POINTS_PER_LINE = 200


def parse_firmware_boards(spec: str) -> tuple[str, ...]:
    """'' -> (), 'lvdt_base,lvdt_sprung' -> both ('lvdt' is short for both); a bad name raises ValueError."""
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if names == ["lvdt"]:
        return FIRMWARE_SIM_BOARDS
    unknown = sorted(set(names) - set(FIRMWARE_SIM_BOARDS))
    if unknown:
        raise ValueError(
            f"firmware_boards: {unknown} cannot run as firmware in the sim; use '' or any of "
            f"{', '.join(FIRMWARE_SIM_BOARDS)} (or 'lvdt' for both)"
        )
    return tuple(dict.fromkeys(names))


@dataclass(frozen=True)
class FirmwareBoardsConfig:
    """Which of the sim plant's boards run as the real firmware (a bad name is refused, naming the others)."""

    firmware_boards: str = ""

    def __post_init__(self) -> None:
        parse_firmware_boards(self.firmware_boards)


FIRMWARE_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "firmware_boards",
            "boards run as the real firmware under simavr instead of emulators: '' or "
            "'lvdt_base,lvdt_sprung' ('lvdt' = both; docs/firmware.md)",
            read_only=True,
        )
    ]
)


def conditioner_volts(position_m: float) -> float:
    """LVDT conditioner output [V] for a core position [m], limited to the ADC's 0..5 V."""
    if not math.isfinite(position_m):
        return 0.0
    return min(5.0, max(0.0, 2.5 + VOLTS_PER_METER * position_m))


class FirmwareLvdtBoard:
    """The LVDT firmware in a lockstep harness, with the rig-facing interface of an emulated board."""

    board_kind = "lvdt"

    def __init__(
        self,
        name: str,
        *,
        link_path: str | Path | None = None,
        seed: int = 1,
        clock_ppm: float = 0.0,
        grid_hz: float = INPUT_GRID_HZ,
        eeprom_name: str | None = "",
    ) -> None:
        """``eeprom_name``: the IDN name written to the board's EEPROM ('' = ``name``; None = none, so the
        board names its kind)."""
        self.name = name
        self.sample_rate_hz = float(grid_hz)  # what the rig schedules: the input grid, not the board's rate
        self.firmware = FirmwareBoard(
            "lvdt",
            link_path=link_path,
            lockstep=True,
            name=name if eeprom_name == "" else eeprom_name,
            seed=seed,
            clock_ppm=clock_ppm,
        )
        self.firmware.command("SIG 0 TABLE")
        self.backlog_lines = 0
        self.host_connected = False
        self.runs = 0
        self._pending: list[tuple[float, float]] = []
        self._last_t: float | None = None
        self._running = False

    @property
    def port(self) -> str:
        return self.firmware.port

    def emit(self, t_s: float, position_m: float) -> None:
        """The conditioner's output at plant time ``t_s`` (sent to the harness at the next ``service``)."""
        self._pending.append((t_s, conditioner_volts(position_m)))

    def service(self) -> None:
        """Collect the previous run, then start the AVR on the points emitted since (returns at once)."""
        self.finish()
        if self._pending:
            self._send_points()
        if self._last_t is not None:  # without new points this only refreshes the backlog count
            # one grid step short of the last point: a conversion's sample-and-hold instant (12 us after it
            # starts) then still falls inside the table
            self.firmware.send(f"RUN {self._last_t - 1.0 / self.sample_rate_hz!r}")
            self._running = True

    def flush(self) -> None:
        """Nothing to write: the harness sends the firmware's own UART bytes (the rig calls this per step)."""

    def inject_fault(self, fault: str, **options: float) -> None:
        """``garbage`` (random bytes after a line, ``probability`` per line) or ``restart`` (reset)."""
        self.finish()
        if fault == "garbage":
            self.firmware.command(f"GARBAGE {float(options.get('probability', 1.0))!r}")
        elif fault == "restart":
            self.firmware.reset()
        else:
            raise ValueError(f"firmware boards support the faults 'garbage' and 'restart', not {fault!r}")

    def clear_faults(self) -> None:
        self.finish()
        self.firmware.command("GARBAGE 0")

    def close(self) -> None:
        self.firmware.close()

    def finish(self) -> None:
        """Wait for the run in flight (the harness's control channel is then free for other commands)."""
        if not self._running:
            return
        reply = self.firmware.read_reply()
        fields = reply.split()
        if len(fields) != 4 or fields[0] != "DONE":
            raise RuntimeError(f"{self.name}: unexpected harness reply {reply!r}")
        self._running = False
        self.runs += 1
        self.backlog_lines = int(fields[2])
        self.host_connected = fields[3] == "1"

    def _send_points(self) -> None:
        points = self._pending
        self._pending = []
        if self._last_t is not None and points[0][0] - self._last_t > 1.5 / self.sample_rate_hz:
            # the rig stopped emitting (an LVDT dropout fault): the conditioner output is lost meanwhile
            step = 1.0 / self.sample_rate_hz
            points = [(self._last_t + step, 0.0), (points[0][0] - step, 0.0), *points]
        for i in range(0, len(points), POINTS_PER_LINE):
            chunk = points[i : i + POINTS_PER_LINE]
            self.firmware.send("PTS 0 " + " ".join(f"{t:.9f} {v:.7f}" for t, v in chunk))
        self._last_t = points[-1][0]


def open_sim_boards(
    config: SimConfig, device_dir: Path | None, firmware_boards: str | Sequence[str] = ()
) -> dict[str, BoardEmulator]:
    """The rig's four boards (sim/rig.py ``open_boards``) with ``firmware_boards`` run as firmware; each
    firmware board's crystal is off by a drift drawn in +/- ``config.lvdt_clock_drift_ppm`` (per seed)."""
    spec = firmware_boards if isinstance(firmware_boards, str) else ",".join(firmware_boards)
    names = parse_firmware_boards(spec)
    boards = open_boards(config, device_dir)
    links = board_links(config)
    rng = np.random.default_rng([config.seed, 3])
    drift = config.lvdt_clock_drift_ppm
    try:
        for i, name in enumerate(names):
            boards[name].close()
            firmware_board = FirmwareLvdtBoard(
                name,
                link_path=None if device_dir is None else Path(device_dir) / links[name],
                eeprom_name=name if config.named_boards else None,
                seed=config.seed * 16 + i + 1,
                clock_ppm=float(rng.uniform(-drift, drift)),
            )
            boards[name] = cast(BoardEmulator, firmware_board)  # what the rig uses of a board, it has
    except Exception:
        for board in boards.values():
            board.close()
        raise
    return boards
